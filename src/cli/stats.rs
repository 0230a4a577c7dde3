//! `lifemap stats --map M`: `GET /v1/maps/{map}/stats` as a readable summary.

use std::fmt::Write;

use clap::Args;
use serde_json::Value;

use super::{Remote, cell, num, print_json, resolve_map, table};

#[derive(Debug, Args)]
pub struct StatsArgs {
    #[command(flatten)]
    pub remote: Remote,
    /// Map id or name.
    #[arg(long)]
    pub map: String,
}

pub async fn run_stats(args: StatsArgs) -> anyhow::Result<()> {
    let client = args.remote.client()?;
    let map = resolve_map(&client, &args.map).await?;
    let stats = client.stats(&map).await?;
    if args.remote.json {
        return print_json(&stats);
    }
    print!("{}", stats_summary(&stats));
    Ok(())
}

fn megabytes(v: &Value) -> String {
    v.as_f64().map_or_else(|| "-".into(), |b| format!("{:.1} MB", b / 1e6))
}

/// The stats answer as text: sizes, lifelong bounds, storage, relocalization health per region.
pub fn stats_summary(s: &Value) -> String {
    let mut out = String::new();
    let _ = writeln!(
        out,
        "map {}: {} sessions, {} keyframes, {} map points, {} observations",
        cell(&s["map"]),
        cell(&s["sessions"]),
        cell(&s["keyframes"]),
        cell(&s["map_points"]),
        cell(&s["observations"]),
    );
    let _ = writeln!(
        out,
        "places {}, experiences {}, place visits {}; driven {} m ({} keyframes/m)",
        cell(&s["places"]),
        cell(&s["experiences"]),
        cell(&s["place_visits"]),
        num(&s["distance_m"], 1),
        num(&s["keyframes_per_metre"], 2),
    );
    let b = &s["bytes"];
    let _ = writeln!(
        out,
        "storage: keyframes {}, database file {}, index in memory {}; {} posting entries",
        megabytes(&b["keyframes"]),
        megabytes(&b["database_file"]),
        megabytes(&b["index_memory"]),
        cell(&s["posting_entries"]),
    );
    if let Some(c) = s["query_cost_per_keyframe_s"].as_f64() {
        let _ = writeln!(out, "query cost per keyframe: {:.1} µs", c * 1e6);
    }
    let r = &s["relocalization"];
    let by_status: Vec<String> = r["by_status"]
        .as_object()
        .into_iter()
        .flatten()
        .map(|(k, v)| format!("{k} {}", cell(v)))
        .collect();
    let _ = writeln!(
        out,
        "relocalization: {} attempts, {} localized ({:.1} %){}",
        cell(&r["attempts"]),
        cell(&r["localized"]),
        100.0 * r["success_rate"].as_f64().unwrap_or(0.0),
        if by_status.is_empty() { String::new() } else { format!("; {}", by_status.join(", ")) },
    );
    let rows: Vec<Vec<String>> = r["regions"]
        .as_array()
        .into_iter()
        .flatten()
        .map(|g| {
            let ci = &g["success_rate_95"];
            vec![
                format!("{},{}", cell(&g["cell"][0]), cell(&g["cell"][1])),
                format!("{},{}", num(&g["origin"][0], 1), num(&g["origin"][1], 1)),
                cell(&g["attempts"]),
                cell(&g["localized"]),
                format!(
                    "{:.1} % ({:.1}–{:.1})",
                    100.0 * g["success_rate"].as_f64().unwrap_or(0.0),
                    100.0 * ci[0].as_f64().unwrap_or(0.0),
                    100.0 * ci[1].as_f64().unwrap_or(0.0)
                ),
            ]
        })
        .collect();
    if !rows.is_empty() {
        let _ = write!(
            out,
            "\n{}",
            table(&["region", "origin (m)", "attempts", "localized", "success (95 %)"], &rows)
        );
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    #[test]
    fn stats_print_sizes_storage_and_regions() {
        let s = json!({"map": "1", "sessions": 2, "keyframes": 120, "map_points": 3400,
            "observations": 9000, "places": 40, "experiences": 52, "place_visits": 80,
            "posting_entries": 5000, "distance_m": 212.04, "keyframes_per_metre": 0.566,
            "bytes": {"keyframes": 3_200_000, "database_file": 12_100_000, "index_memory": 1_000_000},
            "query_cost_per_keyframe_s": 0.0000021,
            "relocalization": {"attempts": 4, "localized": 3, "success_rate": 0.75,
                "by_status": {"localized": 3, "not_localized": 1},
                "regions": [{"cell": [0, -1], "origin": [0.0, -10.0], "attempts": 4,
                    "localized": 3, "success_rate": 0.75, "success_rate_95": [0.3, 0.95]}]}});
        let t = stats_summary(&s);
        for want in [
            "map 1: 2 sessions, 120 keyframes, 3400 map points",
            "driven 212.0 m (0.57 keyframes/m)",
            "database file 12.1 MB",
            "query cost per keyframe: 2.1 µs",
            "4 attempts, 3 localized (75.0 %); localized 3, not_localized 1",
            "0,-1    0.0,-10.0",
            "75.0 % (30.0–95.0)",
        ] {
            assert!(t.contains(want), "{want:?} missing from\n{t}");
        }
    }
}
