//! The kernel registry (`stylenet::kernels::all`) against the WGSL and the source tree: every
//! registered kernel parses and validates with naga (subgroup operations allowed only where the
//! registry says the kernel needs them, and then required), its `@workgroup_size` is the Rust
//! side's, and every kernel declared in src/ is registered.

mod common;

use stylenet::gpu::layout::Layout;
use stylenet::kernels::{all, layouts, Needs};

/// Every .rs file under src/, with its text.
fn sources() -> Vec<(std::path::PathBuf, String)> {
    let mut files = Vec::new();
    let mut stack = vec![std::path::PathBuf::from(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/src"
    ))];
    while let Some(dir) = stack.pop() {
        for entry in std::fs::read_dir(&dir).unwrap().flatten() {
            let path = entry.path();
            if path.is_dir() {
                stack.push(path);
            } else if path.extension().is_some_and(|e| e == "rs") {
                let text = std::fs::read_to_string(&path).unwrap();
                files.push((path, text));
            }
        }
    }
    files
}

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
    for (path, text) in sources() {
        {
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

/// A WGSL type as the Rust type a host struct would give it (`vec2<u32>` -> `[u32; 2]`).
fn rust_name(module: &naga::Module, ty: naga::Handle<naga::Type>) -> String {
    use naga::{ArraySize, ScalarKind, TypeInner};
    let scalar = |s: naga::Scalar| match (s.kind, s.width) {
        (ScalarKind::Uint, 4) => "u32".to_string(),
        (ScalarKind::Sint, 4) => "i32".to_string(),
        (ScalarKind::Float, 4) => "f32".to_string(),
        other => format!("{other:?}"),
    };
    match &module.types[ty].inner {
        TypeInner::Scalar(s) | TypeInner::Atomic(s) => scalar(*s),
        TypeInner::Vector { size, scalar: s } => format!("[{}; {}]", scalar(*s), *size as u32),
        TypeInner::Matrix {
            columns,
            rows,
            scalar: s,
        } => {
            format!("[[{}; {}]; {}]", scalar(*s), *rows as u32, *columns as u32)
        }
        TypeInner::Array {
            base,
            size: ArraySize::Constant(n),
            ..
        } => {
            format!("[{}; {n}]", rust_name(module, *base))
        }
        other => format!("{other:?}"),
    }
}

/// Whether the WGSL struct `ty` of `module` has the host struct's layout: the same size and,
/// field by field, the same names, offsets and types (padding aside). Err says where they
/// differ.
fn same_layout(module: &naga::Module, ty: naga::Handle<naga::Type>, host: &Layout) -> Result<(), String> {
    let naga::TypeInner::Struct { members, span } = &module.types[ty].inner else {
        return Err("not a struct".into());
    };
    if *span as usize != host.size {
        return Err(format!("WGSL size {span}, Rust size {}", host.size));
    }
    // Padding (fields named `_...`) is padding on either side: `_pad: [u32; 2]` against
    // `_pad0: u32, _pad1: u32`. The size check above covers it.
    let members: Vec<&naga::StructMember> = members
        .iter()
        .filter(|m| !m.name.as_deref().unwrap_or("_").starts_with('_'))
        .collect();
    let fields: Vec<_> = host.fields.iter().filter(|f| !f.name.starts_with('_')).collect();
    if members.len() != fields.len() {
        return Err(format!(
            "WGSL has {} fields, Rust {}",
            members.len(),
            fields.len()
        ));
    }
    for (m, f) in members.iter().zip(fields) {
        let (wgsl_ty, rust_ty) = (rust_name(module, m.ty), f.ty.replace(' ', "").replace(';', "; "));
        if m.name.as_deref() != Some(f.name) || m.offset as usize != f.offset || wgsl_ty != rust_ty {
            return Err(format!(
                "WGSL field {:?} at {} ({wgsl_ty}), Rust {} at {} ({rust_ty})",
                m.name, m.offset, f.name, f.offset
            ));
        }
    }
    Ok(())
}

/// Every struct the host shares with WGSL matches, field by field, the WGSL struct of its
/// name in every registered kernel (and the two render pipelines' shaders) that declares one; each is
/// declared once, by `gpu_struct!`, and listed in `kernels::layouts`.
#[test]
fn every_host_struct_matches_its_wgsl_field_by_field() {
    let hosts = layouts();
    let mut matched = vec![0usize; hosts.len()];
    let mut modules: Vec<(String, naga::Module)> = all()
        .iter()
        // The generated co-lanes entries declare their generic kernel's structs.
        .filter(|r| !r.generated)
        .map(|r| {
            (
                r.kernel.name.to_string(),
                naga::front::wgsl::parse_str(r.kernel.source).unwrap(),
            )
        })
        .collect();
    // The two render pipelines' shaders (the preview, the raster-pipeline benchmark).
    for (name, source) in [
        ("render/preview", stylenet::render::preview::SHADER),
        ("render/raster_pipeline", stylenet::render::bench::SOURCE),
    ] {
        modules.push((name.into(), naga::front::wgsl::parse_str(source).unwrap()));
    }
    let mut failures = Vec::new();
    for (kernel, module) in &modules {
        for (ty, t) in module.types.iter() {
            let Some(name) = t.name.as_deref() else { continue };
            // Two modules may each have a struct of one name (PoolParams): the kernel's must
            // match one of them.
            let candidates: Vec<usize> = (0..hosts.len()).filter(|&i| hosts[i].name == name).collect();
            if candidates.is_empty() {
                continue;
            }
            let results: Vec<Result<(), String>> = candidates
                .iter()
                .map(|&i| same_layout(module, ty, &hosts[i]))
                .collect();
            match candidates.iter().zip(&results).find(|(_, r)| r.is_ok()) {
                Some((&i, _)) => matched[i] += 1,
                None => failures.push(format!("{kernel}: {name}: {results:?}")),
            }
        }
    }
    assert!(
        failures.is_empty(),
        "host and WGSL layouts differ:\n{}",
        failures.join("\n")
    );
    for (host, n) in hosts.iter().zip(&matched) {
        // Vertex buffers are checked by wgpu against the pipeline's vertex layout instead.
        if host.name != "Vertex" {
            assert!(
                *n > 0,
                "{}: no kernel declares a WGSL struct of that name",
                host.name
            );
        }
    }
    // Declared once: every `#[repr(C)]` struct in src/ is a `gpu_struct!`, and every one is in
    // `layouts()`.
    let mut declared = Vec::new();
    for (path, text) in sources() {
        let file = path.display().to_string();
        if file.ends_with("gpu/layout.rs") {
            continue;
        }
        assert!(
            !text.contains("#[repr(C)]"),
            "{file}: a #[repr(C)] struct outside gpu_struct!"
        );
        for (i, _) in text.match_indices("gpu_struct! {") {
            // The first line after the call that declares the struct (docs and derives come
            // before it).
            let name = text[i..]
                .lines()
                .map(str::trim_start)
                .find_map(|l| {
                    ["pub struct ", "pub(crate) struct ", "struct "]
                        .iter()
                        .find_map(|p| l.strip_prefix(p))
                })
                .and_then(|r| r.split([' ', '{']).next())
                .unwrap();
            declared.push(name.to_string());
        }
    }
    let mut listed: Vec<String> = hosts.iter().map(|h| h.name.to_string()).collect();
    declared.sort();
    listed.sort();
    assert_eq!(
        declared, listed,
        "gpu_struct! declarations against kernels::layouts()"
    );
    eprintln!(
        "{} host structs, {} WGSL uses checked",
        hosts.len(),
        matched.iter().sum::<usize>()
    );
}
