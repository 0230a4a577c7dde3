//! A `POST /relocalize` body, JSON or bincode (the first byte chooses), through the route's
//! decoding and `api::validate::relocalize_query`.
#![no_main]

use libfuzzer_sys::fuzz_target;
use lifemap::api::dto::RelocalizeRequest;

fuzz_target!(|data: &[u8]| {
    let Some((&format, body)) = data.split_first() else { return };
    let request = if format & 1 == 0 {
        lifemap::api::extract::decode_json::<RelocalizeRequest>(body).ok()
    } else {
        lifemap::codec::decode_bincode::<RelocalizeRequest>(body).ok()
    };
    if let Some(request) = request {
        let _ = lifemap::api::validate::relocalize_query(&request, lifemap::api::Limits::default().max_keypoints);
    }
});
