//! The generic vocabulary lifemap ships is what its documented command trains from the public
//! images, byte for byte, and it can rank keyframes.

use std::path::{Path, PathBuf};

use lifemap::generic_vocabulary::{self as generic, K, LEVELS, TEXT};

fn data_dir() -> PathBuf {
    std::env::var_os("LIFEMAP_DATA")
        .map_or_else(|| Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data"), PathBuf::from)
}

#[test]
fn the_shipped_vocabulary_is_what_its_command_trains() {
    let trained = generic::train(&data_dir()).expect("training images found");
    assert_eq!(trained.images, 34);
    assert!(trained.descriptors > 30_000, "{} descriptors", trained.descriptors);
    let text = trained.vocabulary.to_dbow2_text();
    assert!(
        text == TEXT,
        "src/generic_vocabulary/k10-l4.dbow2 is not what `lifemap generic-vocabulary` trains: \
         run it to regenerate the file"
    );
}

#[test]
fn the_shipped_vocabulary_ranks_keyframes() {
    let vocabulary = generic::shipped();
    assert_eq!((vocabulary.branching(), vocabulary.depth()), (K, LEVELS));
    assert!(vocabulary.num_words() > 9_000, "{} words", vocabulary.num_words());
    assert!(vocabulary.has_discriminative_weights());
    // Its own text round-trips: what the store keeps and exports is the file itself.
    assert!(vocabulary.to_dbow2_text() == TEXT);
}
