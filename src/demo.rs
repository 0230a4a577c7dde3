//! `lifemap demo`: the whole mission end to end on the embedded default, in under a minute.
//! Starts a server in-process on a temporary database, simulates a small aliased warehouse with two
//! sessions (day and night), uploads them over HTTP in batches and prints what is stored.

use std::time::Instant;

use anyhow::Context;

use crate::api::ApiConfig;
use crate::client::{Client, SessionFile, WireFormat};
use crate::server::{RunningServer, ServerConfig};
use crate::sim::{self, Appearance, FileOptions, SimConfig};

/// Convert a simulator session into the upload schema through its JSON form (the same bytes
/// `lifemap sim` writes and `lifemap upload` reads).
pub fn upload_file(s: &sim::SimSession, seed: u64) -> anyhow::Result<SessionFile> {
    let file = sim::SessionFile::from_session(s, seed, FileOptions::default());
    Ok(serde_json::from_value(serde_json::to_value(&file)?)?)
}

pub async fn run(seed: u64) -> anyhow::Result<()> {
    let started = Instant::now();
    let dir = tempfile::tempdir()?;
    let config = ServerConfig {
        db: dir.path().join("demo.db"),
        listen: "127.0.0.1:0".parse()?,
        api: ApiConfig::default(),
    };
    let server = RunningServer::start(&config).await?;
    println!("lifemap demo: server on {} with database {}", server.url(), config.db.display());

    let mut sim_config = SimConfig::small();
    sim_config.seed = seed;
    sim_config.sessions = vec![Appearance::Day, Appearance::Night];
    let world = sim::simulate(&sim_config).context("simulating the warehouse")?;
    println!(
        "simulated warehouse: {} aisles × {} bays, {} landmarks ({:.0} % unique per rack), \
         {} sessions, {} kidnapped queries",
        sim_config.world.aisles,
        sim_config.world.bays,
        world.world.landmarks.len(),
        100.0 * sim_config.world.unique_fraction,
        world.sessions.len(),
        world.queries.len()
    );

    let client = Client::new(&server.url());
    let map = client.create_map("demo-warehouse").await?;
    for s in &world.sessions {
        let file = upload_file(s, seed)?;
        let t = Instant::now();
        let (session, accepted) =
            client.upload_session(&map.id, &file, 50, WireFormat::Bincode).await?;
        let info = client.get_session(&map.id, &session).await?;
        println!(
            "uploaded session {session} ({}, robot {}): {accepted} keyframes in {:.2} s, \
             in map frame: {}",
            s.appearance,
            s.robot,
            t.elapsed().as_secs_f64(),
            info.in_map_frame
        );
    }
    let stats = client.get_json(&format!("/v1/maps/{}/stats", map.id)).await?;
    println!(
        "stored map {}: {} sessions, {} keyframes, {} map points, {} observations, {} bytes of \
         keyframe arrays",
        map.id,
        stats["sessions"],
        stats["keyframes"],
        stats["map_points"],
        stats["observations"],
        stats["bytes"]["keyframes"]
    );
    let first = client.get_keyframe(&map.id, "1").await?;
    println!(
        "keyframe 1 ({}): {} keypoints, {} observed points, pose {:?}",
        first.client_id,
        first.keypoints.len(),
        first.points.len(),
        first.pose.position
    );
    server.stop().await?;
    println!("demo finished in {:.1} s", started.elapsed().as_secs_f64());
    Ok(())
}
