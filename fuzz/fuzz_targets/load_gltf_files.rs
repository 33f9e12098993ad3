//! A .gltf with companion files: the input is split into a JSON part and up to three resource
//! files (the first bytes give the split points), so the fuzzer explores URIs, buffers and
//! images resolved through a FileSet.
#![no_main]
use libfuzzer_sys::fuzz_target;
use stylenet::io::{load, FileSet};

fuzz_target!(|data: &[u8]| {
    if data.len() < 4 {
        return;
    }
    let mut cuts: Vec<usize> = data[..3].iter().map(|&b| 4 + (b as usize * data.len()) / 256).collect();
    cuts.sort_unstable();
    let body = &data[3..];
    let mut parts = Vec::new();
    let mut start = 0;
    for c in cuts {
        let end = c.saturating_sub(3).clamp(start, body.len());
        parts.push(&body[start..end]);
        start = end;
    }
    parts.push(&body[start..]);
    let mut files = FileSet::new();
    files.insert("model.gltf", parts[0].to_vec());
    for (name, part) in ["buffer.bin", "texture.png", "Textures/colormap.png"].iter().zip(&parts[1..]) {
        files.insert(name, part.to_vec());
    }
    let _ = load(&files, "model.gltf");
});
