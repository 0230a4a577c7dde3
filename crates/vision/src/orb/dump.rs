//! Feature dumps: a flat, dependency-free file per image so other tools (vocabulary training,
//! benchmarks) can use real ORB features without running the extractor.
//!
//! File layout (all little-endian, no padding, no header beyond the count):
//! ```text
//! u32 n
//! n × { f32 x, f32 y, u8 octave, f32 angle }   // 13 bytes each; level-0 pixels, degrees
//! n × [u8; 32]                                 // descriptors, OpenCV byte/bit order
//! ```
//! Total size `4 + 45·n` bytes. Keypoint `i` belongs to descriptor `i`.

use std::path::{Path, PathBuf};

use super::error::OrbError;
use super::extractor::{Features, OrbExtractor};
use super::gray::GrayImage;
use lifemap_geometry::features::{Descriptor, Keypoint};

const KEYPOINT_BYTES: usize = 13;

/// Serialises features in the dump layout.
pub fn encode_dump(f: &Features) -> Result<Vec<u8>, OrbError> {
    if f.keypoints.len() != f.descriptors.len() {
        return Err(OrbError::Dump(format!(
            "{} keypoints but {} descriptors",
            f.keypoints.len(),
            f.descriptors.len()
        )));
    }
    let n =
        u32::try_from(f.len()).map_err(|_| OrbError::Dump("more than u32::MAX features".into()))?;
    let mut out = Vec::with_capacity(4 + f.len() * (KEYPOINT_BYTES + Descriptor::BYTES));
    out.extend_from_slice(&n.to_le_bytes());
    for k in &f.keypoints {
        out.extend_from_slice(&k.x.to_le_bytes());
        out.extend_from_slice(&k.y.to_le_bytes());
        out.push(k.octave);
        out.extend_from_slice(&k.angle.to_le_bytes());
    }
    for d in &f.descriptors {
        out.extend_from_slice(&d.0);
    }
    Ok(out)
}

/// Parses the dump layout; rejects truncated or over-long input.
pub fn decode_dump(bytes: &[u8]) -> Result<Features, OrbError> {
    let err = |m: String| OrbError::Dump(m);
    let (head, rest) = bytes
        .split_first_chunk::<4>()
        .ok_or_else(|| err("shorter than the 4-byte count".into()))?;
    let n = u32::from_le_bytes(*head) as usize;
    let expect = n
        .checked_mul(KEYPOINT_BYTES + Descriptor::BYTES)
        .ok_or_else(|| err(format!("count {n} overflows")))?;
    if rest.len() != expect {
        return Err(err(format!(
            "count {n} needs {expect} bytes after the header, found {}",
            rest.len()
        )));
    }
    let (kps, descs) = rest.split_at(n * KEYPOINT_BYTES);
    let f32_at = |c: &[u8], i: usize| f32::from_le_bytes([c[i], c[i + 1], c[i + 2], c[i + 3]]);
    let keypoints = kps
        .chunks_exact(KEYPOINT_BYTES)
        .map(|c| Keypoint { x: f32_at(c, 0), y: f32_at(c, 4), octave: c[8], angle: f32_at(c, 9) })
        .collect();
    let descriptors = Descriptor::vec_from_bytes(descs)
        .ok_or_else(|| err("descriptor block not a multiple of 32".into()))?;
    Ok(Features { keypoints, descriptors })
}

pub fn write_dump(path: impl AsRef<Path>, f: &Features) -> Result<(), OrbError> {
    let path = path.as_ref();
    if let Some(dir) = path.parent() {
        std::fs::create_dir_all(dir).map_err(|e| OrbError::io(dir, e))?;
    }
    std::fs::write(path, encode_dump(f)?).map_err(|e| OrbError::io(path, e))
}

pub fn read_dump(path: impl AsRef<Path>) -> Result<Features, OrbError> {
    let path = path.as_ref();
    decode_dump(&std::fs::read(path).map_err(|e| OrbError::io(path, e))?)
}

/// Is this file a colour/intensity image worth extracting from? PNG/JPEG, and not a depth map
/// by the naming used in `shared/data` (`depth/…`, `*_depth.png`, `*.depth.png`).
fn is_intensity_image(path: &Path) -> bool {
    let ext = path.extension().and_then(|e| e.to_str()).map(str::to_ascii_lowercase);
    let is_image = matches!(ext.as_deref(), Some("png" | "jpg" | "jpeg"));
    let name = path.file_name().and_then(|n| n.to_str()).unwrap_or("");
    let in_depth_dir = path.components().any(|c| c.as_os_str() == "depth");
    is_image && !in_depth_dir && !name.contains("_depth.") && !name.contains(".depth.")
}

/// All intensity images below `folder` (recursive), sorted by path.
pub fn dataset_images(folder: impl AsRef<Path>) -> Result<Vec<PathBuf>, OrbError> {
    let mut out = Vec::new();
    let mut stack = vec![folder.as_ref().to_path_buf()];
    while let Some(dir) = stack.pop() {
        for entry in std::fs::read_dir(&dir).map_err(|e| OrbError::io(&dir, e))? {
            let path = entry.map_err(|e| OrbError::io(&dir, e))?.path();
            if path.is_dir() {
                stack.push(path);
            } else if is_intensity_image(&path) {
                out.push(path);
            }
        }
    }
    out.sort();
    Ok(out)
}

/// Features of every intensity image in `folders` (recursive), in path order, extracted on
/// `threads` worker threads (≥ 1). Fails on the first unreadable image.
pub fn descriptors_of_dataset(
    extractor: &OrbExtractor,
    folders: &[PathBuf],
    threads: usize,
) -> Result<Vec<(PathBuf, Features)>, OrbError> {
    let mut images = Vec::new();
    for f in folders {
        images.extend(dataset_images(f)?);
    }
    let threads = threads.clamp(1, images.len().max(1));
    let chunk = images.len().div_ceil(threads).max(1);
    let results: Vec<Result<Vec<(PathBuf, Features)>, OrbError>> = std::thread::scope(|s| {
        let handles: Vec<_> = images
            .chunks(chunk)
            .map(|part| {
                s.spawn(move || {
                    part.iter()
                        .map(|p| Ok((p.clone(), extractor.extract(&GrayImage::open(p)?))))
                        .collect::<Result<Vec<_>, OrbError>>()
                })
            })
            .collect();
        handles
            .into_iter()
            .map(|h| {
                h.join()
                    .unwrap_or_else(|_| Err(OrbError::Dump("extraction thread panicked".into())))
            })
            .collect()
    });
    let mut out = Vec::with_capacity(images.len());
    for r in results {
        out.extend(r?);
    }
    Ok(out)
}

/// What [`dump_dataset_features`] wrote.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct FeatureDump {
    pub images: usize,
    pub features: usize,
    pub files: Vec<PathBuf>,
}

/// Extracts every intensity image under each dataset folder of `data_root` and writes
/// `out_root/<dataset>/<path inside the dataset, extension replaced by .bin>`, e.g.
/// `tum_fr2_desk/slambook2_ch11_loop/1.png` → `out_root/tum_fr2_desk/slambook2_ch11_loop/1.bin`.
pub fn dump_dataset_features(
    extractor: &OrbExtractor,
    data_root: impl AsRef<Path>,
    out_root: impl AsRef<Path>,
    threads: usize,
) -> Result<FeatureDump, OrbError> {
    let data_root = data_root.as_ref();
    let out_root = out_root.as_ref();
    let all = descriptors_of_dataset(extractor, &[data_root.to_path_buf()], threads)?;
    let mut summary = FeatureDump::default();
    for (path, features) in all {
        let rel = path.strip_prefix(data_root).map_err(|_| {
            OrbError::Dump(format!("{} is outside {}", path.display(), data_root.display()))
        })?;
        let target = out_root.join(rel).with_extension("bin");
        write_dump(&target, &features)?;
        summary.images += 1;
        summary.features += features.len();
        summary.files.push(target);
    }
    Ok(summary)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn dump_round_trips_and_rejects_truncation() {
        let f = Features {
            keypoints: vec![
                Keypoint { x: 1.5, y: 2.25, octave: 3, angle: 359.5 },
                Keypoint { x: 600.0, y: 0.0, octave: 0, angle: 0.0 },
            ],
            descriptors: vec![Descriptor([7; 32]), Descriptor([0xA5; 32])],
        };
        let bytes = encode_dump(&f).unwrap();
        assert_eq!(bytes.len(), 4 + 45 * 2);
        assert_eq!(&bytes[..4], &2u32.to_le_bytes());
        assert_eq!(bytes[4 + 8], 3); // octave byte of keypoint 0
        assert_eq!(decode_dump(&bytes).unwrap(), f);
        assert!(decode_dump(&bytes[..bytes.len() - 1]).is_err());
        assert!(decode_dump(&[1, 0]).is_err());
        assert_eq!(decode_dump(&0u32.to_le_bytes()).unwrap(), Features::default());
    }

    proptest::proptest! {
        #[test]
        fn dump_round_trips_any_features(
            raw in proptest::collection::vec((0f32..4000.0, 0f32..4000.0, 0u8..8, 0f32..360.0, proptest::array::uniform32(0u8..=255)), 0..50)
        ) {
            let f = Features {
                keypoints: raw.iter().map(|&(x, y, octave, angle, _)| Keypoint { x, y, octave, angle }).collect(),
                descriptors: raw.iter().map(|r| Descriptor(r.4)).collect(),
            };
            let bytes = encode_dump(&f).unwrap();
            proptest::prop_assert_eq!(bytes.len(), 4 + 45 * raw.len());
            proptest::prop_assert_eq!(decode_dump(&bytes).unwrap(), f);
        }
    }

    #[test]
    fn depth_maps_are_not_feature_sources() {
        assert!(is_intensity_image(Path::new("a/rgb/1.png")));
        assert!(is_intensity_image(Path::new("a/seq-01/frame-000000.color.jpg")));
        assert!(!is_intensity_image(Path::new("a/depth/1.png")));
        assert!(!is_intensity_image(Path::new("a/1_depth.png")));
        assert!(!is_intensity_image(Path::new("a/frame-000000.depth.png")));
        assert!(!is_intensity_image(Path::new("a/1.pgm")));
    }
}
