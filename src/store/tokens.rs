//! Token rows: insert, look up by public id, list, revoke, mark used. Only SQL here; what a
//! token may do is decided in [`crate::auth`].

use super::{Dialect, Store, StoreError, dynamic};

/// A token as stored (its hash, never its secret).
#[derive(Debug, Clone, sqlx::FromRow)]
pub struct TokenRow {
    pub id: i64,
    pub name: String,
    pub public_id: String,
    pub hash: String,
    pub scope: String,
    pub limited: i64,
    pub created_at: String,
    pub last_used_at: Option<String>,
    pub revoked_at: Option<String>,
}

/// A token to insert.
pub struct NewToken<'a> {
    pub name: &'a str,
    pub public_id: &'a str,
    pub hash: &'a str,
    pub scope: &'a str,
    /// `Some(ids)`: limited to these missions.
    pub missions: Option<&'a [i64]>,
}

/// What an insert did.
#[derive(Debug)]
pub enum TokenInsert {
    Inserted(TokenRow),
    /// A token of that name exists (revoked tokens keep their names); nothing was written.
    NameTaken,
    /// A listed mission does not exist; nothing was written.
    NoSuchMission(i64),
}

const TOKEN_COLUMNS: &str =
    "id, name, public_id, hash, scope, limited, created_at, last_used_at, revoked_at";

impl Store {
    /// Inserts a token and its mission grants in one transaction.
    pub async fn insert_token(&self, token: &NewToken<'_>) -> Result<TokenInsert, StoreError> {
        // The first statement writes, so the transaction takes the write lock at once (waiting
        // up to the busy timeout) instead of failing to upgrade from a read.
        let mut tx = self.write_tx().await?;
        let inserted = on!(tx.conn(), |c, d| {
            let id: Option<(i64,)> = sqlx::query_as(dynamic(format!(
                "INSERT INTO tokens (name, public_id, hash, scope, limited, created_at) \
                 VALUES ($1, $2, $3, $4, $5, {}) ON CONFLICT (name) DO NOTHING RETURNING id",
                d.now()
            )))
            .bind(token.name)
            .bind(token.public_id)
            .bind(token.hash)
            .bind(token.scope)
            .bind(i64::from(token.missions.is_some()))
            .fetch_optional(&mut *c)
            .await?;
            let Some(id) = id else {
                return Ok(TokenInsert::NameTaken);
            };
            for &mission in token.missions.unwrap_or(&[]) {
                let exists: Option<(i64,)> =
                    sqlx::query_as("SELECT id FROM missions WHERE id = $1")
                        .bind(mission)
                        .fetch_optional(&mut *c)
                        .await?;
                if exists.is_none() {
                    return Ok(TokenInsert::NoSuchMission(mission));
                }
                sqlx::query(
                    "INSERT INTO token_missions (token_id, mission_id) VALUES ($1, $2) \
                     ON CONFLICT DO NOTHING",
                )
                .bind(id.0)
                .bind(mission)
                .execute(&mut *c)
                .await?;
            }
            let row: TokenRow = sqlx::query_as(dynamic(format!(
                "SELECT {TOKEN_COLUMNS} FROM tokens WHERE id = $1"
            )))
            .bind(id.0)
            .fetch_one(&mut *c)
            .await?;
            row
        });
        tx.commit().await?;
        Ok(TokenInsert::Inserted(inserted))
    }

    /// The token with this public id, revoked or not.
    pub async fn token_by_public_id(
        &self,
        public_id: &str,
    ) -> Result<Option<TokenRow>, StoreError> {
        let mut reader = self.reader().await?;
        Ok(on!(reader.conn(), |c, d| {
            sqlx::query_as(dynamic(format!(
                "SELECT {TOKEN_COLUMNS} FROM tokens WHERE public_id = $1"
            )))
            .bind(public_id)
            .fetch_optional(&mut *c)
            .await?
        }))
    }

    /// Every token, oldest first.
    pub async fn tokens(&self) -> Result<Vec<TokenRow>, StoreError> {
        let mut reader = self.reader().await?;
        Ok(on!(reader.conn(), |c, d| {
            sqlx::query_as(dynamic(format!(
                "SELECT {TOKEN_COLUMNS} FROM tokens ORDER BY id"
            )))
            .fetch_all(&mut *c)
            .await?
        }))
    }

    /// The missions a token is limited to.
    pub async fn token_missions(&self, token: i64) -> Result<Vec<i64>, StoreError> {
        let mut reader = self.reader().await?;
        let rows: Vec<(i64,)> = on!(reader.conn(), |c, d| {
            sqlx::query_as(
                "SELECT mission_id FROM token_missions WHERE token_id = $1 ORDER BY mission_id",
            )
            .bind(token)
            .fetch_all(&mut *c)
            .await?
        });
        Ok(rows.into_iter().map(|r| r.0).collect())
    }

    /// Whether any token is not revoked.
    pub async fn any_active_token(&self) -> Result<bool, StoreError> {
        let mut reader = self.reader().await?;
        let row: (i64,) = on!(reader.conn(), |c, d| {
            let sql = match d {
                Dialect::Sqlite => "SELECT EXISTS (SELECT 1 FROM tokens WHERE revoked_at IS NULL)",
                // EXISTS is a boolean on PostgreSQL.
                Dialect::Postgres => {
                    "SELECT (EXISTS (SELECT 1 FROM tokens WHERE revoked_at IS NULL))::int::bigint"
                }
            };
            sqlx::query_as(sql).fetch_one(&mut *c).await?
        });
        Ok(row.0 != 0)
    }

    /// Revokes the token of this name; `None` if there is none, else whether it was active.
    pub async fn revoke_token(&self, name: &str) -> Result<Option<bool>, StoreError> {
        let mut writer = self.writer().await?;
        let done = on!(writer.conn(), |c, d| {
            sqlx::query(dynamic(format!(
                "UPDATE tokens SET revoked_at = {} WHERE name = $1 AND revoked_at IS NULL",
                d.now()
            )))
            .bind(name)
            .execute(&mut *c)
            .await?
            .rows_affected()
        });
        drop(writer);
        if done > 0 {
            return Ok(Some(true));
        }
        let mut reader = self.reader().await?;
        let known: Option<(i64,)> = on!(reader.conn(), |c, d| {
            sqlx::query_as("SELECT id FROM tokens WHERE name = $1")
                .bind(name)
                .fetch_optional(&mut *c)
                .await?
        });
        Ok(known.map(|_| false))
    }

    /// Records that a token was used now.
    pub async fn touch_token(&self, id: i64) -> Result<(), StoreError> {
        let mut writer = self.writer().await?;
        on!(writer.conn(), |c, d| {
            sqlx::query(dynamic(format!(
                "UPDATE tokens SET last_used_at = {} WHERE id = $1",
                d.now()
            )))
            .bind(id)
            .execute(&mut *c)
            .await?;
        });
        Ok(())
    }
}
