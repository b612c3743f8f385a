//! A fresh database on the PostgreSQL server `--postgres` names, for one run of part B; dropped
//! afterwards (also when the part failed).

use anyhow::Context;
use sqlx::Connection;

/// A database made for one run.
pub(super) struct Scratch {
    /// Its URL, for `cocoa serve --db`.
    pub(super) url: String,
    server: String,
    name: String,
}

impl Scratch {
    pub(super) async fn create(server: &str) -> anyhow::Result<Scratch> {
        let nanos = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)?
            .as_nanos();
        let name = format!("cocoa_bench_{}_{nanos}", std::process::id());
        let mut admin = sqlx::PgConnection::connect(server)
            .await
            .context("cannot connect to the --postgres server")?;
        sqlx::query(sqlx::AssertSqlSafe(format!("CREATE DATABASE \"{name}\"")))
            .execute(&mut admin)
            .await
            .context("cannot create a database on the --postgres server")?;
        admin.close().await.ok();
        Ok(Scratch {
            url: with_database(server, &name)?,
            server: server.to_string(),
            name,
        })
    }

    /// Drops the database (the daemons on it must have stopped).
    pub(super) async fn drop_database(self) -> anyhow::Result<()> {
        let mut admin = sqlx::PgConnection::connect(&self.server).await?;
        sqlx::query(sqlx::AssertSqlSafe(format!(
            "DROP DATABASE IF EXISTS \"{}\" WITH (FORCE)",
            self.name
        )))
        .execute(&mut admin)
        .await
        .with_context(|| format!("cannot drop the database {}", self.name))?;
        admin.close().await.ok();
        Ok(())
    }
}

/// `url` with its database replaced by `name`.
fn with_database(url: &str, name: &str) -> anyhow::Result<String> {
    let (scheme, rest) = url
        .split_once("://")
        .context("--postgres: not a postgres:// URL")?;
    let authority_end = rest.find(['/', '?']).unwrap_or(rest.len());
    let (authority, tail) = rest.split_at(authority_end);
    let query = tail.find('?').map_or("", |q| &tail[q..]);
    Ok(format!("{scheme}://{authority}/{name}{query}"))
}
