//! The kernel registry (`stylenet::kernels::all`) against the WGSL and the source tree: every
//! registered kernel parses and validates with naga (subgroup operations allowed only where the
//! registry says the kernel needs them, and then required), its `@workgroup_size` is the Rust
//! side's, and every kernel declared in src/ is registered.

mod common;

use stylenet::kernels::{all, Needs};

/// Whether `module` validates without subgroup operations.
fn validates_without_subgroups(module: &naga::Module) -> bool {
    naga::valid::Validator::new(
        naga::valid::ValidationFlags::all(),
        naga::valid::Capabilities::empty(),
    )
    .validate(module)
    .is_ok()
}

#[test]
fn every_registered_kernel_compiles_with_naga() {
    let registry = all();
    let mut names = std::collections::HashSet::new();
    let mut generated = 0;
    for r in &registry {
        let k = r.kernel;
        assert!(names.insert(k.name), "{} registered twice", k.name);
        generated += r.generated as usize;
        let module = common::checked_module(k, r.needs == Needs::Subgroups);
        // The generated entries share their generic kernel's subgroup helpers; checking that
        // each of the 52 also fails without subgroups would double this test's 35 s.
        if r.needs == Needs::Subgroups && !r.generated {
            assert!(
                !validates_without_subgroups(&module),
                "{}: marked as needing subgroups, but validates without",
                k.name
            );
        }
        for entry in &module.entry_points {
            assert_eq!(
                entry.stage,
                naga::ShaderStage::Compute,
                "{} {}",
                k.name,
                entry.name
            );
        }
    }
    // Native builds register the generated co-lanes entries too.
    assert!(generated > 0);
    eprintln!(
        "{} kernels ({generated} generated), {} need subgroups",
        registry.len(),
        registry.iter().filter(|r| r.needs == Needs::Subgroups).count()
    );
}

/// Every `kernel!`, `prefixed_kernel!` or `conv_kernel!` declaration in src/ names a registered
/// kernel, so a kernel added without registering it fails here.
#[test]
fn every_declared_kernel_is_registered() {
    let registered: std::collections::HashSet<&str> = all().iter().map(|r| r.kernel.name).collect();
    let mut declared = Vec::new();
    let mut stack = vec![std::path::PathBuf::from(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/src"
    ))];
    while let Some(dir) = stack.pop() {
        for entry in std::fs::read_dir(&dir).unwrap().flatten() {
            let path = entry.path();
            if path.is_dir() {
                stack.push(path);
                continue;
            }
            if path.extension().is_none_or(|e| e != "rs") {
                continue;
            }
            let text = std::fs::read_to_string(&path).unwrap();
            for macro_name in ["kernel!(", "prefixed_kernel!(", "conv_kernel!("] {
                for (i, _) in text.match_indices(macro_name) {
                    // `crate::kernel!(` and `prefixed_kernel!(` both contain `kernel!(`: take
                    // each call once, by its own macro's name.
                    let before = &text[..i];
                    if macro_name == "kernel!("
                        && (before.ends_with("prefixed_") || before.ends_with("conv_"))
                    {
                        continue;
                    }
                    let rest = text[i + macro_name.len()..].trim_start();
                    // Macro definitions (`$path:literal`) are not declarations.
                    if let Some(name) = rest.strip_prefix('"').and_then(|r| r.split('"').next()) {
                        declared.push((path.display().to_string(), name.to_string()));
                    }
                }
            }
        }
    }
    assert!(declared.len() > 30, "{declared:?}");
    for (file, name) in &declared {
        assert!(
            registered.contains(name.as_str()),
            "{file}: kernel {name} is not in stylenet::kernels::all()"
        );
    }
}
