//! Any bytes as a .glb (or .gltf JSON): the loader returns a model or an error, never panics,
//! hangs or runs out of memory.
#![no_main]
use libfuzzer_sys::fuzz_target;
use stylenet::io::{load, FileSet};

fuzz_target!(|data: &[u8]| {
    let mut files = FileSet::new();
    files.insert("fuzz.glb", data.to_vec());
    let _ = load(&files, "fuzz.glb");
});
