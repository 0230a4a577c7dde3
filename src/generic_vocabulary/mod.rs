//! The generic vocabulary lifemap ships (k = 10, L = 4, seed 0): trained on the ORB features
//! (default configuration, 1000 per image) of the public indoor images in [`TRAINING_SETS`]
//! (`../shared/data`, sources in its `SOURCES.md`). A new map uses it until it has its own
//! (automatic training or an import replaces it and re-indexes), so a map answers from its first
//! keyframe. Reproduce the file byte for byte with
//! `lifemap generic-vocabulary --data ../shared/data --out src/generic_vocabulary/k10-l4.dbow2`.

use std::path::{Path, PathBuf};
use std::sync::{Arc, OnceLock};

use crate::orb::{GrayImage, OrbConfig, OrbExtractor};
use crate::vocab::{TrainParams, Vocabulary};

/// The shipped vocabulary as DBoW2 text.
pub const TEXT: &str = include_str!("k10-l4.dbow2");
pub const K: u32 = 10;
pub const LEVELS: u32 = 4;

/// Image folders (under the data directory) and file suffix of the training set.
pub const TRAINING_SETS: [(&str, &str); 5] = [
    ("tum_fr1_xyz/rgb", ".png"),
    ("tum_fr2_desk/rgb", ".png"),
    ("tum_fr3_long_office_household/rgb", ".png"),
    ("slambook2_ch5_rgbd/color", ".png"),
    ("icl_nuim_living_room_slambook2/color", ".png"),
];

/// The shipped vocabulary, parsed once.
pub fn shipped() -> Arc<Vocabulary> {
    static PARSED: OnceLock<Arc<Vocabulary>> = OnceLock::new();
    PARSED
        .get_or_init(|| {
            // The file is checked by `tests/generic_vocabulary.rs`; a parse failure is a build bug.
            Arc::new(Vocabulary::from_dbow2_text(TEXT).expect("the shipped vocabulary parses"))
        })
        .clone()
}

/// What [`train`] read and built.
#[derive(Debug)]
pub struct Trained {
    pub vocabulary: Vocabulary,
    pub images: usize,
    pub descriptors: usize,
}

/// Train the generic vocabulary from the images of [`TRAINING_SETS`] under `data`.
pub fn train(data: &Path) -> Result<Trained, String> {
    let images = training_images(data)?;
    let extractor = OrbExtractor::new(OrbConfig::default()).map_err(|e| e.to_string())?;
    let documents = images
        .iter()
        .map(|path| {
            let image = GrayImage::open(path).map_err(|e| format!("{}: {e}", path.display()))?;
            Ok(extractor.extract(&image).descriptors)
        })
        .collect::<Result<Vec<_>, String>>()?;
    let params = TrainParams { branching: K, depth: LEVELS, seed: 0, ..TrainParams::default() };
    let vocabulary = crate::vocab::train(&documents, &params).map_err(|e| e.to_string())?;
    Ok(Trained {
        vocabulary,
        images: images.len(),
        descriptors: documents.iter().map(Vec::len).sum(),
    })
}

/// Every training image, in a fixed order (set order, then file name).
pub fn training_images(data: &Path) -> Result<Vec<PathBuf>, String> {
    let mut all = Vec::new();
    for (dir, suffix) in TRAINING_SETS {
        let folder = data.join(dir);
        let entries =
            std::fs::read_dir(&folder).map_err(|e| format!("{}: {e}", folder.display()))?;
        let mut images: Vec<PathBuf> = entries
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| p.to_string_lossy().ends_with(suffix))
            .collect();
        if images.is_empty() {
            return Err(format!("no {suffix} images in {}", folder.display()));
        }
        images.sort();
        all.extend(images);
    }
    Ok(all)
}
