//! `l2rsi key …`: create, list and revoke API keys.

use super::open_store;
use crate::config::Config;
use clap::Subcommand;

#[derive(Debug, Subcommand)]
pub enum KeyCommand {
    /// Create a key and print its secret (shown only now).
    Create {
        /// Who or what uses it, e.g. `fleet-backend-eu`.
        #[arg(long)]
        name: String,
        /// Scopes: admin, query, read (repeat or comma-separate).
        #[arg(long = "scope", required = true, value_delimiter = ',')]
        scopes: Vec<String>,
        /// Print `{"key": …, "secret": …}` instead of the secret alone.
        #[arg(long)]
        json: bool,
    },
    /// List keys (never their secrets).
    List {
        /// Print the keys as JSON (as `GET /v1/keys` answers).
        #[arg(long)]
        json: bool,
    },
    /// Revoke a key by id; it is refused at once by every server on this database.
    Revoke { id: String },
}

pub async fn key_command(config: &Config, command: KeyCommand) -> anyhow::Result<()> {
    use crate::app::keys;
    let store = open_store(config).await?;
    match command {
        KeyCommand::Create { name, scopes, json } => {
            let scopes = crate::auth::parse_scopes(&scopes.join(",")).map_err(anyhow::Error::msg)?;
            let created = keys::create_key(store.as_ref(), keys::CreateKey { name, scopes }).await?;
            if json {
                println!("{}", serde_json::to_string(&created)?);
            } else {
                eprintln!(
                    "created key {} ({}); its secret is shown only now:",
                    created.key.id,
                    crate::auth::format_scopes(&created.key.scopes)
                );
                println!("{}", created.secret);
            }
        }
        KeyCommand::List { json } => {
            let list = keys::list_keys(store.as_ref()).await?;
            if json {
                println!("{}", serde_json::to_string_pretty(&serde_json::json!({ "keys": list }))?);
                return Ok(());
            }
            if list.is_empty() {
                println!("no keys");
            }
            for k in list {
                println!(
                    "{}\t{}\t{}\t{}",
                    k.id,
                    k.name,
                    crate::auth::format_scopes(&k.scopes),
                    if k.revoked_at_ms.is_some() { "revoked" } else { "active" }
                );
            }
        }
        KeyCommand::Revoke { id } => {
            keys::revoke_key(store.as_ref(), &id).await?;
            println!("revoked key {id}");
        }
    }
    Ok(())
}
