//! DBoW2 text vocabularies (`PUT /vocabulary`): parse; what parses must export to text that
//! parses to the same export, and must transform descriptors.
#![no_main]

use libfuzzer_sys::fuzz_target;
use lifemap::features::Descriptor;
use lifemap::vocab::Vocabulary;

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else { return };
    let Ok(vocabulary) = Vocabulary::from_dbow2_text(text) else { return };
    let exported = vocabulary.to_dbow2_text();
    let again = Vocabulary::from_dbow2_text(&exported).expect("an export parses");
    assert_eq!(again.to_dbow2_text(), exported, "export → import → export changed the text");
    let descriptors: Vec<Descriptor> = data
        .chunks_exact(32)
        .take(8)
        .map(|c| Descriptor(c.try_into().expect("32 bytes")))
        .collect();
    let _ = vocabulary.transform(&descriptors);
});
