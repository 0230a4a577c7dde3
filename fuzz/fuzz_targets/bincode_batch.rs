//! An `application/x-bincode` keyframe batch through what the upload route runs before its
//! transaction: `codec::decode_bincode`, then `api::validate::batch`.
#![no_main]

use libfuzzer_sys::fuzz_target;
use lifemap::api::dto::KeyframeBatch;

fuzz_target!(|data: &[u8]| {
    if let Ok(batch) = lifemap::codec::decode_bincode::<KeyframeBatch>(data) {
        let _ = lifemap::api::validate::batch(&batch, 1000, lifemap::api::Limits::default().max_keypoints);
    }
});
