//! Descriptor matching between a query frame and a candidate keyframe's map points.
//!
//! ORB-SLAM's recipe (Mur-Artal et al.): Hamming nearest neighbour (one POPCNT per 64 bits) with
//! a Lowe ratio test and an absolute distance cap, optionally restricted to pairs that share a
//! vocabulary node (BoW feature vectors), made one-to-one, and finally filtered by the
//! rotation-consistency histogram (a correct set of matches rotates all keypoints by about the
//! same in-plane angle).

pub mod hamming;
pub mod orientation;

pub use hamming::{
    DescriptorSet, FeatureVector, Match, MatchOptions, MatchingError, TH_HIGH, TH_LOW,
    match_brute_force, match_by_feature_vectors,
};
pub use orientation::{HISTOGRAM_BINS, rotation_consistent};
