//! One-off check for the port of tools/gen_colanes.py to `texture::conv2d_colanes_unrolled`:
//! every entry's generated module is byte-identical to the module `gpu::entry_source` cut
//! from the committed shaders/texture/conv2d_colanes_unrolled.wgsl, with either weights
//! binding. Goes with the committed file.

use stylenet::texture::conv2d::{CONV2D_COLANES_STORAGE_KERNEL, CONV2D_COLANES_UNIFORM_KERNEL};
use stylenet::texture::conv2d_colanes_unrolled::{entries, module_source};

const COMMITTED: &str = include_str!("../shaders/texture/conv2d_colanes_unrolled.wgsl");

#[test]
fn generated_entries_are_byte_identical_to_the_committed_file() {
    let committed: Vec<&str> = COMMITTED
        .lines()
        .filter_map(|l| l.strip_prefix("// ENTRY "))
        .collect();
    let generated: Vec<&str> = entries().map(|e| e.name).collect();
    assert_eq!(generated, committed);
    for generic in [&CONV2D_COLANES_UNIFORM_KERNEL, &CONV2D_COLANES_STORAGE_KERNEL] {
        let whole = format!("{}{COMMITTED}", generic.source);
        for entry in entries() {
            let want = stylenet::gpu::entry_source(&whole, entry.name).expect("blocks");
            let got = module_source(generic.source, entry);
            assert!(got == want, "{} ({}) differs", entry.name, generic.name);
        }
    }
}
