//! Synthetic descriptor sets for tests and benchmarks (deterministic for a seed).

use lifemap_geometry::features::Descriptor;
use lifemap_geometry::rng::SplitMix64;

/// Random descriptor.
pub fn random_descriptor(rng: &mut SplitMix64) -> Descriptor {
    Descriptor::from_words([rng.next_u64(), rng.next_u64(), rng.next_u64(), rng.next_u64()])
}

/// A random mask whose bits are set independently with probability 2^-`log2_inv_p`
/// (AND of `log2_inv_p` random words).
fn sparse_mask(rng: &mut SplitMix64, log2_inv_p: u32) -> [u64; 4] {
    let mut m = [u64::MAX; 4];
    for _ in 0..log2_inv_p {
        for w in m.iter_mut() {
            *w &= rng.next_u64();
        }
    }
    m
}

/// `d` with each bit flipped with probability 2^-`log2_inv_p` (3 → 1/8, as ANCHORS.md's
/// database entries; 5 → ~3 %).
pub fn flip_bits(d: &Descriptor, rng: &mut SplitMix64, log2_inv_p: u32) -> Descriptor {
    let m = sparse_mask(rng, log2_inv_p);
    let w = d.words();
    Descriptor::from_words([w[0] ^ m[0], w[1] ^ m[1], w[2] ^ m[2], w[3] ^ m[3]])
}

/// `n_docs` documents of `per_doc` descriptors drawn around `n_centers` random centres (each
/// bit flipped with probability 1/16): clustered like real ORB descriptors are, roughly.
pub fn clustered_documents(
    seed: u64,
    n_centers: usize,
    n_docs: usize,
    per_doc: usize,
) -> Vec<Vec<Descriptor>> {
    let mut rng = SplitMix64::new(seed);
    let centers: Vec<Descriptor> = (0..n_centers).map(|_| random_descriptor(&mut rng)).collect();
    (0..n_docs)
        .map(|_| {
            (0..per_doc)
                .map(|_| {
                    let c = &centers[rng.below_u64(n_centers as u64) as usize];
                    flip_bits(c, &mut rng, 4)
                })
                .collect()
        })
        .collect()
}
