//! A JSON keyframe batch through what the upload route runs before its transaction:
//! `api::extract::decode_json`, then `api::validate::batch`.
#![no_main]

use libfuzzer_sys::fuzz_target;
use lifemap::api::dto::KeyframeBatch;

fuzz_target!(|data: &[u8]| {
    if let Ok(batch) = lifemap::api::extract::decode_json::<KeyframeBatch>(data) {
        let _ = lifemap::api::validate::batch(&batch, 1000, lifemap::api::Limits::default().max_keypoints);
    }
});
