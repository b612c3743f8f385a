//! API tokens: who may do what.
//!
//! A token has a name, a scope and optionally a list of missions it is limited to. Scopes nest:
//! `read` (every GET), `write` (read, and every change to missions: create, ask, observe,
//! abandon, external trials, teams, demonstrations, delete), `admin` (write, and tokens). A token
//! limited to missions sees only those (others are "not found") and cannot create missions; an
//! admin token cannot be limited (it could make itself an unlimited one).
//!
//! The secret is `cocoa_<public id>_<key>`: 64 bits of public id (to find the row) and 256 bits
//! of key from the thread's cryptographic generator. It is shown once at creation; the database
//! keeps only the public id and the SHA-256 of the whole secret (a hash of a high-entropy secret
//! needs no salt or stretching), compared in constant time. Neither the secret nor its hash is
//! ever logged.
//!
//! The CLI (on the database file, before the daemon starts) and the REST routes share this one
//! implementation; the HTTP layer decides which scope a route needs.

use std::collections::HashMap;
use std::sync::Mutex;
use std::time::{Duration, Instant};

use rand::Rng;
use sha2::{Digest, Sha256};
use subtle::ConstantTimeEq;
use thiserror::Error;

use crate::domain::Name;
use crate::store::{NewToken, Store, StoreError, TokenInsert, TokenRow};

/// What a token may do; each scope includes the ones before it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum Scope {
    Read,
    Write,
    Admin,
}

impl Scope {
    pub const NAMES: [&'static str; 3] = ["read", "write", "admin"];

    pub fn parse(text: &str) -> Option<Scope> {
        match text {
            "read" => Some(Scope::Read),
            "write" => Some(Scope::Write),
            "admin" => Some(Scope::Admin),
            _ => None,
        }
    }

    pub fn as_str(self) -> &'static str {
        match self {
            Scope::Read => "read",
            Scope::Write => "write",
            Scope::Admin => "admin",
        }
    }
}

impl std::fmt::Display for Scope {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

/// Who a request comes from.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Principal {
    /// No authentication: `--no-auth`, or a loopback daemon whose database holds no token.
    Anonymous,
    /// A valid token.
    Token {
        id: i64,
        name: String,
        scope: Scope,
        /// `Some`: limited to these missions.
        missions: Option<Vec<i64>>,
    },
}

impl Principal {
    /// The name logged for audit (`-` when anonymous).
    pub fn name(&self) -> &str {
        match self {
            Principal::Anonymous => "-",
            Principal::Token { name, .. } => name,
        }
    }

    /// Whether the scope covers `needed`.
    pub fn allows(&self, needed: Scope) -> bool {
        match self {
            Principal::Anonymous => true,
            Principal::Token { scope, .. } => *scope >= needed,
        }
    }

    /// Whether the principal may see mission `id`.
    pub fn sees(&self, id: i64) -> bool {
        match self {
            Principal::Token {
                missions: Some(m), ..
            } => m.contains(&id),
            _ => true,
        }
    }

    /// The token whose grants limit the missions seen, if any.
    pub fn limited_token(&self) -> Option<i64> {
        match self {
            Principal::Token {
                id,
                missions: Some(_),
                ..
            } => Some(*id),
            _ => None,
        }
    }
}

/// A token as shown to people (never its secret).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TokenInfo {
    pub name: String,
    pub scope: Scope,
    pub missions: Option<Vec<i64>>,
    pub created_at: String,
    pub last_used_at: Option<String>,
    pub revoked_at: Option<String>,
}

#[derive(Debug, Error)]
pub enum AuthError {
    #[error("{field}: {reason}")]
    Invalid { field: String, reason: String },
    #[error("{0}")]
    Conflict(String),
    #[error("{0}")]
    NotFound(String),
    #[error("storage: {0}")]
    Store(#[from] StoreError),
    #[error("stored token {0}: unknown scope")]
    Corrupt(String),
}

/// How long a token's `last_used_at` may lag behind its real last use (writing it on every
/// request would turn every read into a write).
pub const LAST_USED_PRECISION: Duration = Duration::from_secs(60);

const PREFIX: &str = "cocoa_";

/// The tokens of one database.
pub struct Tokens {
    store: Store,
    /// When each token's `last_used_at` was last written.
    touched: Mutex<HashMap<i64, Instant>>,
}

fn sha256_hex(secret: &str) -> String {
    hex::encode(Sha256::digest(secret.as_bytes()))
}

/// A fresh secret and its public id.
fn generate() -> (String, String) {
    let mut rng = rand::rng();
    let mut public = [0u8; 8];
    let mut key = [0u8; 32];
    rng.fill_bytes(&mut public);
    rng.fill_bytes(&mut key);
    let public = hex::encode(public);
    let secret = format!("{PREFIX}{public}_{}", hex::encode(key));
    (public, secret)
}

/// The public id of a secret of the right shape.
fn public_id(secret: &str) -> Option<&str> {
    let (public, key) = secret.strip_prefix(PREFIX)?.split_once('_')?;
    let hex = |s: &str, n: usize| s.len() == n && s.bytes().all(|b| b.is_ascii_hexdigit());
    (hex(public, 16) && hex(key, 64)).then_some(public)
}

impl Tokens {
    pub fn new(store: Store) -> Self {
        Tokens {
            store,
            touched: Mutex::default(),
        }
    }

    async fn info(&self, row: TokenRow) -> Result<TokenInfo, AuthError> {
        let scope = Scope::parse(&row.scope).ok_or_else(|| AuthError::Corrupt(row.name.clone()))?;
        let missions = if row.limited != 0 {
            Some(self.store.token_missions(row.id).await?)
        } else {
            None
        };
        Ok(TokenInfo {
            name: row.name,
            scope,
            missions,
            created_at: row.created_at,
            last_used_at: row.last_used_at,
            revoked_at: row.revoked_at,
        })
    }

    /// Creates a token; returns it and its secret (shown once, never stored).
    pub async fn create(
        &self,
        name: &str,
        scope: Scope,
        missions: Option<Vec<i64>>,
    ) -> Result<(TokenInfo, String), AuthError> {
        let name = Name::parse(name, "name").map_err(|e| AuthError::Invalid {
            field: "name".into(),
            reason: e.to_string(),
        })?;
        if let Some(m) = &missions {
            if scope == Scope::Admin {
                // An admin makes tokens: limited to missions, it could make itself an
                // unlimited one.
                return Err(AuthError::Invalid {
                    field: "missions".into(),
                    reason: "missions: an admin token reaches every mission; limit a read or write token instead".into(),
                });
            }
            if m.is_empty() {
                return Err(AuthError::Invalid {
                    field: "missions".into(),
                    reason: "missions: give at least one mission, or none to reach every mission"
                        .into(),
                });
            }
            if let Some(bad) = m.iter().find(|&&id| id < 1) {
                return Err(AuthError::Invalid {
                    field: "missions".into(),
                    reason: format!("missions: {bad} is not a mission id"),
                });
            }
        }
        let (public, secret) = generate();
        let hash = sha256_hex(&secret);
        let row = self
            .store
            .insert_token(&NewToken {
                name: name.as_str(),
                public_id: &public,
                hash: &hash,
                scope: scope.as_str(),
                missions: missions.as_deref(),
            })
            .await?;
        match row {
            TokenInsert::Inserted(row) => Ok((self.info(row).await?, secret)),
            TokenInsert::NameTaken => Err(AuthError::Conflict(format!(
                "a token named {:?} exists already (revoked tokens keep their names)",
                name.as_str()
            ))),
            TokenInsert::NoSuchMission(id) => Err(AuthError::Invalid {
                field: "missions".into(),
                reason: format!("missions: there is no mission {id}"),
            }),
        }
    }

    /// Every token, oldest first (never a secret).
    pub async fn list(&self) -> Result<Vec<TokenInfo>, AuthError> {
        let mut out = Vec::new();
        for row in self.store.tokens().await? {
            out.push(self.info(row).await?);
        }
        Ok(out)
    }

    /// Revokes a token by name; revoking a revoked token is a no-op.
    pub async fn revoke(&self, name: &str) -> Result<(), AuthError> {
        match self.store.revoke_token(name).await? {
            Some(_) => Ok(()),
            None => Err(AuthError::NotFound(format!("no token named {name:?}"))),
        }
    }

    /// Whether any token is not revoked.
    pub async fn any_active(&self) -> Result<bool, AuthError> {
        Ok(self.store.any_active_token().await?)
    }

    /// The principal a secret stands for; `None` for a secret of the wrong shape, an unknown
    /// or a revoked token.
    pub async fn authenticate(&self, secret: &str) -> Result<Option<Principal>, AuthError> {
        let Some(public) = public_id(secret) else {
            return Ok(None);
        };
        let Some(row) = self.store.token_by_public_id(public).await? else {
            return Ok(None);
        };
        let matches: bool = sha256_hex(secret)
            .as_bytes()
            .ct_eq(row.hash.as_bytes())
            .into();
        if !matches || row.revoked_at.is_some() {
            return Ok(None);
        }
        let id = row.id;
        self.touch(id).await?;
        let info = self.info(row).await?;
        Ok(Some(Principal::Token {
            id,
            name: info.name,
            scope: info.scope,
            missions: info.missions,
        }))
    }

    /// Writes `last_used_at` at most once per [`LAST_USED_PRECISION`] per token.
    async fn touch(&self, id: i64) -> Result<(), AuthError> {
        let due = {
            let mut touched = self.touched.lock().expect("touched lock");
            let now = Instant::now();
            let due = touched
                .get(&id)
                .is_none_or(|t| now.duration_since(*t) >= LAST_USED_PRECISION);
            if due {
                touched.insert(id, now);
            }
            due
        };
        if due {
            self.store.touch_token(id).await?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn secrets_have_256_bits_of_key_and_a_public_id() {
        let (public, secret) = generate();
        assert_eq!(public_id(&secret), Some(public.as_str()));
        assert_eq!(secret.len(), PREFIX.len() + 16 + 1 + 64);
        let (other_public, other) = generate();
        assert_ne!(secret, other);
        assert_ne!(public, other_public);
        for bad in [
            "",
            "cocoa_",
            "cocoa_0123456789abcdef",
            "cocoa_0123456789abcdef_00",
            "bearer cocoa_0123456789abcdef_0000000000000000000000000000000000000000000000000000000000000000",
            "cocoa_0123456789abcdeg_0000000000000000000000000000000000000000000000000000000000000000",
        ] {
            assert_eq!(public_id(bad), None, "{bad}");
        }
    }

    #[test]
    fn scopes_nest() {
        assert!(Scope::Admin > Scope::Write && Scope::Write > Scope::Read);
        let read = Principal::Token {
            id: 1,
            name: "r".into(),
            scope: Scope::Read,
            missions: Some(vec![3]),
        };
        assert!(read.allows(Scope::Read) && !read.allows(Scope::Write));
        assert!(read.sees(3) && !read.sees(4));
        assert_eq!(read.limited_token(), Some(1));
        assert!(Principal::Anonymous.allows(Scope::Admin) && Principal::Anonymous.sees(9));
        for name in Scope::NAMES {
            assert_eq!(Scope::parse(name).map(Scope::as_str), Some(name));
        }
    }
}
