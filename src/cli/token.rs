//! `cocoa token`: create, list and revoke API tokens on the database file itself, so that the
//! first token exists before the daemon starts (and in a container, before it serves).

use std::process::ExitCode;

use anyhow::Context;

use crate::auth::{Scope, Tokens};
use crate::store::{Db, DbOptions, Store};

use super::finish;

/// The flags of `cocoa token`.
#[derive(clap::Args)]
pub struct Args {
    #[command(subcommand)]
    command: Command,
    /// The database: a SQLite file, or a `postgres://` URL (as for `cocoa serve`).
    #[arg(
        long,
        env = "COCOA_DB",
        default_value = "cocoa.db",
        global = true,
        value_name = "PATH|URL"
    )]
    db: Db,
}

#[derive(clap::Subcommand)]
pub enum Command {
    /// Create a token and print its secret (shown this once; only its hash is stored).
    Create {
        #[arg(long)]
        name: String,
        /// read (every GET), write (read + every change to missions), admin (write + tokens).
        #[arg(long, value_parser = ["read", "write", "admin"])]
        scope: String,
        /// Limit the token to this mission (repeat for more); without it, every mission.
        #[arg(long = "mission", value_name = "ID")]
        missions: Vec<i64>,
    },
    /// List the tokens (never their secrets).
    List,
    /// Revoke a token by name.
    Revoke { name: String },
}

/// Runs `cocoa token`: the answer on stdout; an error on stderr, exit code 2.
pub fn run(args: Args) -> ExitCode {
    let result = tokens(&args.db, args.command).map(|out| print!("{out}"));
    finish(result, ExitCode::from(2))
}

/// Runs one token command on the database at `db`; returns what to print on stdout (for
/// `create`, the secret alone on one line).
pub fn tokens(db: &Db, command: Command) -> anyhow::Result<String> {
    let runtime = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()?;
    runtime.block_on(async {
        let store = Store::connect(db, &DbOptions::default())
            .await
            .with_context(|| format!("opening {db}"))?;
        let tokens = Tokens::new(store.clone());
        let out = match command {
            Command::Create {
                name,
                scope,
                missions,
            } => {
                let scope = Scope::parse(&scope)
                    .with_context(|| format!("scope {scope:?} is not read, write or admin"))?;
                let missions = (!missions.is_empty()).then_some(missions);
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
