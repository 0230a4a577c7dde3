//! The command-line entry point: simulate and write `session-<i>.json` and `queries.json`.

use std::fmt;
use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

use serde::Serialize;

use super::SimError;
use super::appearance::Appearance;
use super::config::SimConfig;
use super::file::{FileOptions, QueriesFile, SessionFile};
use super::simulate;

/// Size of the simulated building.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, clap::ValueEnum)]
pub enum Preset {
    /// [`SimConfig::default`]: 4 aisles × 20 bays, 2 laps, 1000 features per frame.
    #[default]
    #[value(alias = "default")]
    Full,
    /// [`SimConfig::small`]: for tests and demos.
    Small,
}

/// Arguments of `lifemap sim`. `None` keeps the preset's value.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct SimArgs {
    pub seed: u64,
    pub out_dir: PathBuf,
    pub preset: Preset,
    pub aisles: Option<usize>,
    pub bays: Option<usize>,
    pub unique_fraction: Option<f64>,
    /// One session per entry; empty keeps the preset's (day, night, pallets_moved).
    pub sessions: Vec<Appearance>,
    pub laps: Option<usize>,
    pub queries: Option<usize>,
    pub features_per_frame: Option<usize>,
    pub keyframe_spacing: Option<f64>,
    /// Leave `depth` out of the session files.
    pub omit_depth: bool,
    /// Leave `landmarks` and `points` out of the session files.
    pub omit_landmarks: bool,
}

impl SimArgs {
    /// The validated configuration these arguments describe.
    pub fn config(&self) -> Result<SimConfig, SimError> {
        let mut c = match self.preset {
            Preset::Full => SimConfig::default(),
            Preset::Small => SimConfig::small(),
        };
        c.seed = self.seed;
        if let Some(v) = self.aisles {
            c.world.aisles = v;
        }
        if let Some(v) = self.bays {
            c.world.bays = v;
        }
        if let Some(v) = self.unique_fraction {
            c.world.unique_fraction = v;
        }
        if !self.sessions.is_empty() {
            c.sessions = self.sessions.clone();
        }
        if let Some(v) = self.laps {
            c.route.laps = v;
        }
        if let Some(v) = self.queries {
            c.queries.count = v;
        }
        if let Some(v) = self.features_per_frame {
            c.observation.max_features = v;
        }
        if let Some(v) = self.keyframe_spacing {
            c.route.keyframe_spacing = v;
        }
        c.validate()?;
        Ok(c)
    }

    pub fn file_options(&self) -> FileOptions {
        FileOptions { include_depth: !self.omit_depth, include_landmarks: !self.omit_landmarks }
    }
}

/// What one written session file holds.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SessionSummary {
    pub file: PathBuf,
    pub name: String,
    pub label: String,
    pub keyframes: usize,
    pub keypoints: usize,
    pub points: usize,
    /// Reported minus true position of the last keyframe (in the session frame), metres.
    pub final_drift_m: f64,
}

/// What [`run`] wrote.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SimSummary {
    pub seed: u64,
    pub landmarks: usize,
    pub sessions: Vec<SessionSummary>,
    pub queries_file: PathBuf,
    pub queries_in_map: usize,
    pub queries_out_of_map: usize,
}

impl fmt::Display for SimSummary {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(f, "seed {}: {} landmarks", self.seed, self.landmarks)?;
        for s in &self.sessions {
            writeln!(
                f,
                "  {} ({}): {} keyframes, {} keypoints, {} points, final drift {:.2} m -> {}",
                s.name,
                s.label,
                s.keyframes,
                s.keypoints,
                s.points,
                s.final_drift_m,
                s.file.display()
            )?;
        }
        write!(
            f,
            "  queries: {} in map, {} out of map -> {}",
            self.queries_in_map,
            self.queries_out_of_map,
            self.queries_file.display()
        )
    }
}

/// Simulate according to `args` and write the files into `args.out_dir` (created if missing).
pub fn run(args: &SimArgs) -> Result<SimSummary, RunError> {
    let config = args.config()?;
    let out = simulate(&config)?;
    let dir = &args.out_dir;
    std::fs::create_dir_all(dir).map_err(|source| RunError::Io { path: dir.clone(), source })?;
    let options = args.file_options();
    let mut sessions = Vec::new();
    for s in &out.sessions {
        let path = dir.join(format!("{}.json", s.name));
        write_json(&path, &SessionFile::from_session(s, config.seed, options))?;
        let final_drift_m = s.keyframes.last().map_or(0.0, |k| {
            let truth_in_session = s.world_from_session.inverse() * k.ground_truth;
            (k.pose.translation.vector - truth_in_session.translation.vector).norm()
        });
        sessions.push(SessionSummary {
            file: path,
            name: s.name.clone(),
            label: s.appearance.label().to_string(),
            keyframes: s.keyframes.len(),
            keypoints: s.keyframes.iter().map(|k| k.keypoints.len()).sum(),
            points: s.points.len(),
            final_drift_m,
        });
    }
    let queries_file = dir.join("queries.json");
    let world_from_map = out.sessions[0].world_from_session;
    write_json(
        &queries_file,
        &QueriesFile::from_queries(&out.queries, config.seed, &world_from_map),
    )?;
    let in_map = out.queries.iter().filter(|q| q.in_map).count();
    Ok(SimSummary {
        seed: config.seed,
        landmarks: out.world.landmarks.len(),
        sessions,
        queries_file,
        queries_in_map: in_map,
        queries_out_of_map: out.queries.len() - in_map,
    })
}

fn write_json<T: Serialize>(path: &Path, value: &T) -> Result<(), RunError> {
    let io = |source| RunError::Io { path: path.to_path_buf(), source };
    let mut w = BufWriter::new(File::create(path).map_err(io)?);
    serde_json::to_writer(&mut w, value)
        .map_err(|source| RunError::Json { path: path.to_path_buf(), source })?;
    w.flush().map_err(io)
}

/// Failure of `lifemap sim`: a bad configuration or a file that could not be written.
#[derive(Debug, thiserror::Error)]
pub enum RunError {
    #[error(transparent)]
    Sim(#[from] SimError),
    #[error("cannot write {path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("cannot encode {path}: {source}")]
    Json {
        path: PathBuf,
        #[source]
        source: serde_json::Error,
    },
}
