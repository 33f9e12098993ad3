//! Any bytes as a texture: PNG/JPEG/WebP decoding behind the header budget never panics or
//! allocates past the budget.
#![no_main]
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let _ = stylenet::io::decode_image(data, "fuzz.png");
});
