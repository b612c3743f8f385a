//! `cocoa token`: create, list and revoke API tokens on the database file itself, so that the
//! first token exists before the daemon starts (and in a container, before it serves).

use std::path::Path;

use anyhow::Context;

use crate::auth::{Scope, Tokens};
use crate::store::Store;

pub enum Command {
    Create {
        name: String,
        scope: String,
        missions: Option<Vec<i64>>,
    },
    List,
    Revoke {
        name: String,
    },
}

/// Runs one token command on the database at `db`; returns what to print on stdout (for
/// `create`, the secret alone on one line).
pub fn run(db: &Path, command: Command) -> anyhow::Result<String> {
    let runtime = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()?;
    runtime.block_on(async {
        let store = Store::open(db)
            .await
            .with_context(|| format!("opening {}", db.display()))?;
        let tokens = Tokens::new(store.clone());
        let out = match command {
            Command::Create {
                name,
                scope,
                missions,
            } => {
                let scope = Scope::parse(&scope)
                    .with_context(|| format!("scope {scope:?} is not read, write or admin"))?;
                let (info, secret) = tokens.create(&name, scope, missions).await?;
                eprintln!(
                    "created token {:?} ({} scope{}); the secret below is shown only now",
                    info.name,
                    info.scope,
                    info.missions
                        .as_ref()
                        .map(|m| format!(
                            ", limited to missions {}",
                            m.iter().map(i64::to_string).collect::<Vec<_>>().join(", ")
                        ))
                        .unwrap_or_default()
                );
                format!("{secret}\n")
            }
            Command::List => {
                let mut out = String::from("name\tscope\tmissions\tcreated\tlast used\trevoked\n");
                for t in tokens.list().await? {
                    let missions = t.missions.map_or_else(
                        || "all".to_string(),
                        |m| m.iter().map(i64::to_string).collect::<Vec<_>>().join(","),
                    );
                    out.push_str(&format!(
                        "{}\t{}\t{}\t{}\t{}\t{}\n",
                        t.name,
                        t.scope,
                        missions,
                        t.created_at,
                        t.last_used_at.as_deref().unwrap_or("-"),
                        t.revoked_at.as_deref().unwrap_or("-")
                    ));
                }
                out
            }
            Command::Revoke { name } => {
                tokens.revoke(&name).await?;
                eprintln!("revoked token {name:?}");
                String::new()
            }
        };
        store.close().await;
        Ok(out)
    })
}
