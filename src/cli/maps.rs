//! `lifemap maps list|create|delete` and `lifemap sessions list|close`.

use clap::{Args, Subcommand};
use serde_json::Value;

use super::{Remote, cell, print_json, resolve_map, table, utc};

#[derive(Debug, Args)]
pub struct MapsArgs {
    #[command(flatten)]
    pub remote: Remote,
    #[command(subcommand)]
    pub command: MapsCommand,
}

#[derive(Debug, Subcommand)]
pub enum MapsCommand {
    /// The maps this token may see.
    List,
    /// Create a map.
    Create { name: String },
    /// Delete a map (by id or name) and everything in it.
    Delete { map: String },
}

#[derive(Debug, Args)]
pub struct SessionsArgs {
    #[command(flatten)]
    pub remote: Remote,
    #[command(subcommand)]
    pub command: SessionsCommand,
}

#[derive(Debug, Subcommand)]
pub enum SessionsCommand {
    /// A map's sessions.
    List {
        /// Map id or name.
        #[arg(long)]
        map: String,
    },
    /// Close a session (no more uploads into it).
    Close {
        /// Map id or name.
        #[arg(long)]
        map: String,
        session: String,
    },
}

pub async fn run_maps(args: MapsArgs) -> anyhow::Result<()> {
    let client = args.remote.client()?;
    let json = args.remote.json;
    match args.command {
        MapsCommand::List => {
            let maps = client.list_maps().await?;
            if json {
                return print_json(&maps);
            }
            print!("{}", maps_table(&maps));
        }
        MapsCommand::Create { name } => {
            let map = client.create_map(&name).await?;
            if json {
                return print_json(&serde_json::to_value(&map)?);
            }
            println!("map {} ({}) created", map.id, map.name);
        }
        MapsCommand::Delete { map } => {
            let id = resolve_map(&client, &map).await?;
            let answer = client.delete_map(&id).await?;
            if json {
                return print_json(&answer);
            }
            println!("map {id} deleted");
        }
    }
    Ok(())
}

pub async fn run_sessions(args: SessionsArgs) -> anyhow::Result<()> {
    let client = args.remote.client()?;
    let json = args.remote.json;
    match args.command {
        SessionsCommand::List { map } => {
            let map = resolve_map(&client, &map).await?;
            let sessions = client.list_sessions(&map).await?;
            if json {
                return print_json(&sessions);
            }
            print!("{}", sessions_table(&sessions));
        }
        SessionsCommand::Close { map, session } => {
            let map = resolve_map(&client, &map).await?;
            let answer = client.close_session(&map, &session).await?;
            if json {
                return print_json(&answer);
            }
            println!("session {session} of map {map}: {}", cell(&answer["state"]));
        }
    }
    Ok(())
}

/// `GET /v1/maps` as a table.
pub fn maps_table(maps: &Value) -> String {
    let rows: Vec<Vec<String>> = maps["maps"]
        .as_array()
        .into_iter()
        .flatten()
        .map(|m| vec![cell(&m["id"]), utc(&m["created_at"]), cell(&m["name"])])
        .collect();
    table(&["id", "created (UTC)", "name"], &rows)
}

/// `GET /v1/maps/{map}/sessions` as a table.
pub fn sessions_table(sessions: &Value) -> String {
    let rows: Vec<Vec<String>> = sessions["sessions"]
        .as_array()
        .into_iter()
        .flatten()
        .map(|s| {
            vec![
                cell(&s["id"]),
                cell(&s["robot"]),
                cell(&s["state"]),
                if s["in_map_frame"] == true { "yes".into() } else { "no".into() },
                cell(&s["keyframes"]),
                utc(&s["created_at"]),
                cell(&s["label"]),
            ]
        })
        .collect();
    table(&["id", "robot", "state", "in map frame", "keyframes", "created (UTC)", "label"], &rows)
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    #[test]
    fn sessions_print_one_row_each() {
        let s = json!({"sessions": [
            {"id": "1", "robot": "amr-1", "state": "open", "in_map_frame": true, "keyframes": 12,
             "created_at": 0.0, "label": null},
            {"id": "2", "robot": "amr-2", "state": "merged", "in_map_frame": false, "keyframes": 3,
             "created_at": 0.0, "label": "night"}
        ]});
        let t = sessions_table(&s);
        let lines: Vec<&str> = t.lines().collect();
        assert_eq!(lines.len(), 3, "{t}");
        assert!(lines[1].starts_with("1   amr-1  open") && lines[1].contains(" yes "), "{t}");
        assert!(lines[2].contains("merged") && lines[2].ends_with("night"), "{t}");
        assert!(
            maps_table(&json!({"maps": [{"id": "4", "name": "w", "created_at": 0}]}))
                .contains("4   1970-01-01 00:00:00  w")
        );
    }
}
