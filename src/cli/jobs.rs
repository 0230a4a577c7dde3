//! `lifemap merge` (submit, `--wait` with a progress bar, the report as tables) and
//! `lifemap cull`.

use std::fmt::Write;
use std::path::PathBuf;

use anyhow::Context;
use clap::Args;
use serde_json::Value;

use super::{Remote, cell, num, print_json, resolve_map, table, wait_for_job};

#[derive(Debug, Args)]
pub struct MergeArgs {
    #[command(flatten)]
    pub remote: Remote,
    /// Map id or name.
    #[arg(long)]
    pub map: String,
    /// Sessions to merge into the map frame, e.g. `2,3`.
    #[arg(long, value_delimiter = ',', required = true)]
    pub sessions: Vec<String>,
    /// Run the closure search and the solve and report, but write nothing.
    #[arg(long)]
    pub dry_run: bool,
    /// Wait for the job (progress bar) and print its report.
    #[arg(long)]
    pub wait: bool,
    /// Ground truth for the report's ATE: a JSON array of `{"session", "client_id", "pose"}`
    /// (`T_map←camera`), as `POST /merge` takes it.
    #[arg(long)]
    pub ground_truth: Option<PathBuf>,
}

#[derive(Debug, Args)]
pub struct CullArgs {
    #[command(flatten)]
    pub remote: Remote,
    /// Map id or name.
    #[arg(long)]
    pub map: String,
    /// Report what would be culled without removing anything.
    #[arg(long)]
    pub dry_run: bool,
}

pub async fn run_merge(args: MergeArgs) -> anyhow::Result<()> {
    let client = args.remote.client()?;
    let map = resolve_map(&client, &args.map).await?;
    let truth = match &args.ground_truth {
        Some(path) => {
            let text = std::fs::read_to_string(path)
                .with_context(|| format!("reading {}", path.display()))?;
            Some(
                serde_json::from_str(&text)
                    .with_context(|| format!("{} is not JSON", path.display()))?,
            )
        }
        None => None,
    };
    let accepted = client.merge(&map, &args.sessions, args.dry_run, truth).await?;
    let job = accepted["job"].as_str().context("the server named no job")?.to_owned();
    if !args.wait {
        if args.remote.json {
            return print_json(&accepted);
        }
        println!("merge job {job} queued; follow it with GET /v1/jobs/{job}");
        return Ok(());
    }
    let finished = wait_for_job(&client, &job, "merge").await?;
    if args.remote.json {
        return print_json(&finished);
    }
    print!("{}", merge_report(&finished));
    Ok(())
}

pub async fn run_cull(args: CullArgs) -> anyhow::Result<()> {
    let client = args.remote.client()?;
    let map = resolve_map(&client, &args.map).await?;
    let report = client.cull(&map, args.dry_run).await?;
    if args.remote.json {
        return print_json(&report);
    }
    print!("{}", cull_report(&report));
    Ok(())
}

/// A finished merge job (`GET /v1/jobs/{job}`) as text: what was written, closures used and
/// rejected, one row per session (status, closures, consensus, seam gap), the alignments, the
/// graph, ATE when ground truth was given, and the stage times.
pub fn merge_report(job: &Value) -> String {
    let r = &job["report"];
    let m = &r["merge"];
    let mut out = String::new();
    let dry = r["dry_run"] == true;
    let merged: Vec<String> =
        r["merged_sessions"].as_array().into_iter().flatten().map(cell).collect();
    let _ = writeln!(
        out,
        "merge job {}: {}{}",
        cell(&job["id"]),
        cell(&job["state"]),
        if dry { " (dry run: nothing was written)" } else { "" }
    );
    let _ = writeln!(
        out,
        "{} sessions: {}; keyframes {} {}, points {}",
        if dry { "would merge" } else { "merged" },
        if merged.is_empty() { "none".to_owned() } else { merged.join(", ") },
        if dry { "to move" } else { "moved" },
        cell(&r["keyframes_moved"]),
        cell(&r["points_moved"]),
    );
    let c = &m["closures"];
    let _ = writeln!(
        out,
        "\nclosures: {} tried, {} verified, {} unusable\n  used     {} ({} inter-session, {} intra-session)\n  rejected {} by consistency ({} by the drift gate)",
        cell(&c["tried"]),
        cell(&c["verified"]),
        cell(&c["unusable"]),
        cell(&c["used"]),
        cell(&c["used_inter_session"]),
        cell(&c["used_intra_session"]),
        cell(&c["rejected_by_consistency"]),
        cell(&c["rejected_by_drift_gate"]),
    );
    let sessions = m["sessions"].as_array().cloned().unwrap_or_default();
    let rows: Vec<Vec<String>> = sessions
        .iter()
        .map(|s| {
            let status = match s["status"]["state"].as_str() {
                Some("unconnected") => format!("unconnected: {}", cell(&s["status"]["reason"])),
                Some(other) => other.to_owned(),
                None => "-".into(),
            };
            let seam = &s["seam"];
            let seam = if seam.is_null() {
                "-".to_owned()
            } else {
                format!(
                    "{} m → {} m (loop {} m)",
                    num(&seam["before_m"], 3),
                    num(&seam["after_m"], 3),
                    num(&seam["loop_length_m"], 1)
                )
            };
            vec![
                cell(&s["session"]),
                cell(&s["keyframes"]),
                cell(&s["closures_verified"]),
                cell(&s["closures_used"]),
                cell(&s["consensus_support"]),
                seam,
                status,
            ]
        })
        .collect();
    let _ = write!(
        out,
        "\n{}",
        table(
            &["session", "keyframes", "verified", "used", "consensus", "seam gap", "status"],
            &rows
        )
    );
    let aligned: Vec<Vec<String>> = sessions
        .iter()
        .filter(|s| !s["alignment"].is_null() || !s["t_map_session_after"].is_null())
        .map(|s| vec![cell(&s["session"]), pose(&s["alignment"]), pose(&s["t_map_session_after"])])
        .collect();
    if !aligned.is_empty() {
        let _ = write!(
            out,
            "\nT_map←session (position m; quaternion x y z w)\n{}",
            table(&["session", "by consensus", "after the solve"], &aligned)
        );
    }
    let g = &m["graph"];
    if g.is_null() {
        let _ = writeln!(out, "\ngraph: none (no session was connected)");
    } else {
        let _ = writeln!(
            out,
            "\ngraph: {} keyframes, factors: {} odometry, {} loop, {} prior; cost {} → {} in {} iterations{}; down-weighted loops: {}",
            cell(&g["keyframes"]),
            cell(&g["odometry_factors"]),
            cell(&g["loop_factors"]),
            cell(&g["priors"]),
            num(&g["cost_before"], 3),
            num(&g["cost_after"], 3),
            cell(&g["iterations"]),
            if g["converged"] == true { " (converged)" } else { " (not converged)" },
            g["loops_down_weighted"].as_array().map_or(0, Vec::len),
        );
    }
    let ate = &m["ate"];
    if !ate.is_null() {
        let _ = writeln!(
            out,
            "ATE: {} m unmerged → {} m merged over {} keyframes",
            num(&ate["unmerged_m"], 3),
            num(&ate["merged_m"], 3),
            cell(&ate["keyframes"])
        );
    }
    let t = &m["timings"];
    let _ = writeln!(
        out,
        "time: closure search {} s, consensus {} s, solve {} s, total {} s, write-back {} s",
        num(&t["closure_search_s"], 2),
        num(&t["consensus_s"], 2),
        num(&t["graph_solve_s"], 2),
        num(&t["total_s"], 2),
        num(&r["write_back_seconds"], 2),
    );
    out
}

fn pose(p: &Value) -> String {
    if p.is_null() {
        return "-".into();
    }
    let list = |v: &Value, d: usize| -> String {
        v.as_array().into_iter().flatten().map(|x| num(x, d)).collect::<Vec<_>>().join(" ")
    };
    format!("[{}] [{}]", list(&p["position"], 3), list(&p["quaternion"], 4))
}

/// A `POST /cull` answer as text: counts, the removed keyframes, and why the others stay.
pub fn cull_report(r: &Value) -> String {
    let mut out = String::new();
    let dry = r["dry_run"] == true;
    let culled = r["culled"].as_array().map_or(0, Vec::len);
    let _ = writeln!(
        out,
        "checked {} keyframes: {} {}{}, {} map points {}",
        cell(&r["checked"]),
        culled,
        if dry { "would be culled" } else { "culled" },
        if dry { " (dry run: nothing was removed)" } else { "" },
        cell(&r["points_deleted"]),
        if dry { "would be deleted" } else { "deleted" },
    );
    let verdicts = r["keyframes"].as_array().cloned().unwrap_or_default();
    let removed: Vec<Vec<String>> = verdicts
        .iter()
        .filter(|v| v["decision"] == "remove")
        .map(|v| {
            vec![
                cell(&v["keyframe"]),
                cell(&v["points"]),
                cell(&v["redundant_points"]),
                num(&v["redundancy"], 2),
            ]
        })
        .collect();
    if !removed.is_empty() {
        let _ = write!(
            out,
            "\n{}",
            table(&["keyframe", "points", "redundant", "redundancy"], &removed)
        );
    }
    let mut kept: std::collections::BTreeMap<String, usize> = Default::default();
    for v in verdicts.iter().filter(|v| v["decision"] == "keep") {
        *kept.entry(cell(&v["reason"])).or_default() += 1;
    }
    if !kept.is_empty() {
        let reasons: Vec<String> = kept.iter().map(|(r, n)| format!("{r} {n}")).collect();
        let _ = writeln!(out, "\nkept: {}", reasons.join(", "));
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    #[test]
    fn a_merge_report_shows_closures_sessions_seams_and_ate() {
        let job = json!({"id": "1-3", "state": "done", "report": {
        "dry_run": false, "merged_sessions": ["2"], "keyframes_moved": 40, "points_moved": 900,
        "write_back_seconds": 0.1,
        "merge": {
            "closures": {"tried": 50, "verified": 30, "unusable": 1, "used": 24,
                "used_inter_session": 20, "used_intra_session": 4,
                "rejected_by_consistency": 6, "rejected_by_drift_gate": 2},
            "sessions": [
                {"session": 1, "status": {"state": "in_map"}, "keyframes": 41,
                 "closures_verified": 0, "closures_used": 4, "consensus_support": 0,
                 "alignment": null, "t_map_session_after": null,
                 "seam": {"query": 40, "matched": 1, "loop_length_m": 80.0,
                          "before_m": 0.812, "after_m": 0.021}},
                {"session": 2, "status": {"state": "merged"}, "keyframes": 40,
                 "closures_verified": 30, "closures_used": 20, "consensus_support": 18,
                 "alignment": {"position": [1, 2, 3], "quaternion": [0, 0, 0, 1]},
                 "t_map_session_after": {"position": [1, 2, 3.1], "quaternion": [0, 0, 0, 1]},
                 "seam": null},
                {"session": 3, "status": {"state": "unconnected", "reason": "no consensus"},
                 "keyframes": 5, "closures_verified": 1, "closures_used": 0,
                 "consensus_support": 0, "alignment": null, "t_map_session_after": null,
                 "seam": null}
            ],
            "graph": {"keyframes": 81, "odometry_factors": 79, "loop_factors": 24,
                "priors": 1, "cost_before": 120.5, "cost_after": 3.25, "iterations": 7,
                "converged": true, "loops_down_weighted": []},
            "ate": {"keyframes": 81, "unmerged_m": 0.9, "merged_m": 0.05},
            "timings": {"closure_search_s": 1.0, "consensus_s": 0.1, "graph_solve_s": 0.2,
                "total_s": 1.3}
        }}});
        let text = merge_report(&job);
        for want in [
            "merged sessions: 2; keyframes moved 40, points 900",
            "used     24 (20 inter-session, 4 intra-session)",
            "rejected 6 by consistency (2 by the drift gate)",
            "0.812 m → 0.021 m (loop 80.0 m)",
            "unconnected: no consensus",
            "[1.000 2.000 3.100] [0.0000 0.0000 0.0000 1.0000]",
            "cost 120.500 → 3.250 in 7 iterations (converged)",
            "ATE: 0.900 m unmerged → 0.050 m merged over 81 keyframes",
        ] {
            assert!(text.contains(want), "{want:?} missing from\n{text}");
        }
        let mut dry = job.clone();
        dry["report"]["dry_run"] = json!(true);
        dry["report"]["merge"]["ate"] = json!(null);
        let text = merge_report(&dry);
        assert!(text.contains("dry run: nothing was written") && !text.contains("ATE"), "{text}");
    }

    #[test]
    fn a_cull_report_lists_removals_and_keep_reasons() {
        let r = json!({"dry_run": true, "checked": 3, "culled": ["7"], "points_deleted": 2,
            "keyframes": [
                {"keyframe": "7", "points": 100, "redundant_points": 95, "redundancy": 0.95,
                 "decision": "remove", "reason": "redundant"},
                {"keyframe": "8", "decision": "keep", "reason": "last_witness"},
                {"keyframe": "9", "decision": "keep", "reason": "last_witness"}]});
        let text = cull_report(&r);
        assert!(text.starts_with("checked 3 keyframes: 1 would be culled (dry run"), "{text}");
        assert!(text.contains("7         100     95         0.95"), "{text}");
        assert!(text.contains("kept: last_witness 2"), "{text}");
    }
}
