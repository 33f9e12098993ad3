//! glTF/GLB bytes -> `Mesh`: the default scene flattened (transforms baked, instances repeated,
//! skinned meshes in their bind pose), every primitive as triangles, base-colour materials.
//! Compressed and quantized geometry is first decoded into plain accessors (`meshopt`, `draco`,
//! `quantized`), so what follows reads only those.

use super::edit::{Instance, Source};
use super::files::Resolved;
use super::{draco, images, meshopt, quantized, FileSet, LoadError};
use crate::mesh::{AlphaMode, Material, Mesh, Primitive, Sampler, Wrap};
use glam::{Mat3, Mat4, Vec2, Vec3};
use gltf::mesh::Mode;
use std::collections::HashMap;

/// Required extensions we can honour (the rest refuse the file, naming the extension).
const SUPPORTED_REQUIRED: &[&str] = &[
    "KHR_texture_transform",
    "KHR_materials_transmission",
    "KHR_materials_volume",
    "KHR_materials_clearcoat",
    "KHR_materials_emissive_strength",
    "KHR_materials_ior",
    "KHR_materials_specular",
    "KHR_materials_unlit",
    draco::EXTENSION,
    meshopt::EXTENSION,
    quantized::EXTENSION,
];

/// Above this many vertices or triangles a model is refused before anything is allocated
/// (WebGPU's 128 MiB storage binding holds about 11M vec3 positions; later stages need several
/// buffers per vertex, so 4M keeps a whole pipeline within the limits).
const MAX_ELEMENTS: usize = 4_000_000;
/// Node graphs deeper than this are treated as cyclic or hostile.
const MAX_DEPTH: usize = 256;

/// What the loader learned about the file besides the mesh (for `inspect` and warnings).
#[derive(Clone, Debug, Default, serde::Serialize)]
pub struct ModelInfo {
    pub file: String,
    pub format: String,
    pub generator: Option<String>,
    pub extensions_used: Vec<String>,
    pub extensions_required: Vec<String>,
    pub meshes: usize,
    pub nodes: usize,
    pub skins: usize,
    pub animations: usize,
}

pub struct LoadedModel {
    pub mesh: Mesh,
    pub info: ModelInfo,
    /// Things the user should know that did not stop the load (no UVs, skin dropped, ...).
    pub warnings: Vec<String>,
    /// The input document itself, for an export that edits it rather than rebuilding it
    /// (`export_model`).
    pub source: Option<Source>,
}

/// Loads the glTF or GLB `main` (a path in `files`) into a flattened `Mesh`.
pub fn load(files: &FileSet, main: &str) -> Result<LoadedModel, LoadError> {
    let bytes = files
        .get(main)
        .ok_or_else(|| LoadError::new(main, "file not found"))?;
    load_bytes(files, main, bytes)
}

/// Natively: reads the model at `path`, resolving its external URIs from its folder. Errors
/// and `info.file` name the path as given.
#[cfg(not(target_arch = "wasm32"))]
pub fn load_path(path: &std::path::Path) -> Result<LoadedModel, LoadError> {
    let shown = path.display().to_string();
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let bytes = std::fs::read(path).map_err(|e| LoadError::new(&shown, format!("cannot read ({e})")))?;
    let mut files = FileSet::from_folder(
        path.parent()
            .map(std::path::Path::to_path_buf)
            .unwrap_or_default(),
    );
    files.insert(&name, bytes);
    let mut m = load(&files, &name).map_err(|e| LoadError::new(&shown, e.problem))?;
    m.info.file = shown;
    Ok(m)
}

/// Loads `bytes` (named `main`), resolving external URIs through `files`.
pub fn load_bytes(files: &FileSet, main: &str, bytes: &[u8]) -> Result<LoadedModel, LoadError> {
    let err = |p: String| LoadError::new(main, p);
    let is_glb = bytes.starts_with(b"glTF");
    if bytes.is_empty() {
        return Err(err("the file is empty".into()));
    }
    if !is_glb && !bytes.trim_ascii_start().starts_with(b"{") {
        return Err(err(
            "not a glTF or GLB file (no 'glTF' header and not JSON)".into()
        ));
    }
    let gltf = match gltf::Gltf::from_slice_without_validation(bytes) {
        Ok(g) => g,
        // A glTF 1.0 file rarely parses as 2.0; say what it is rather than what the 2.0 parser
        // tripped on.
        Err(e) => {
            return Err(err(
                probe_version(bytes, is_glb).unwrap_or_else(|| describe_gltf_error(&e))
            ))
        }
    };
    if let Some(problem) = other_major_version(&gltf.document.as_json().asset.version) {
        return Err(err(problem));
    }
    // The typed parse keeps extras as raw text; a document nested past serde_json's recursion
    // limit (hostile, or an exporter's odd extras) loads, but is exported rebuilt.
    let raw_json = raw_json(bytes, is_glb);
    let gltf::Gltf { document, blob } = gltf;
    let doc = &document;
    let json = doc.as_json();

    let unsupported: Vec<&str> = json
        .extensions_required
        .iter()
        .map(|s| s.as_str())
        .filter(|e| !SUPPORTED_REQUIRED.contains(e))
        .collect();
    if !unsupported.is_empty() {
        return Err(err(format!(
            "requires the extension{} {}, which this tool does not support{}",
            if unsupported.len() > 1 { "s" } else { "" },
            unsupported.join(", "),
            hint_for_extensions(&unsupported)
        )));
    }
    // gltf-json's validator indexes the POSITION accessor without a bounds check (found by
    // fuzzing: it panics), so check that index first.
    for (m, mesh) in json.meshes.iter().enumerate() {
        for (p, prim) in mesh.primitives.iter().enumerate() {
            let position = gltf::json::validation::Checked::Valid(gltf::Semantic::Positions);
            if let Some(i) = prim.attributes.get(&position) {
                if i.value() >= json.accessors.len() {
                    return Err(err(format!(
                        "invalid glTF: meshes[{m}].primitives[{p}] POSITION refers to accessor {}, of {}",
                        i.value(),
                        json.accessors.len()
                    )));
                }
            }
        }
    }
    use gltf::json::validation::Validate;
    let mut problems = Vec::new();
    json.validate(json, gltf::json::Path::new, &mut |path, e| {
        let path = path().to_string();
        // Many exporters omit POSITION min/max; bounds are computed here, so do not refuse.
        let bounds = path.ends_with("[\"POSITION\"].min") || path.ends_with("[\"POSITION\"].max");
        // Required extensions were checked above against what this loader (not the gltf
        // crate) supports. Draco's accessors have no bufferView (glTF allows that); one that
        // is still missing after decoding is refused when it is read.
        let ours = path.starts_with("extensionsRequired")
            || (path.ends_with(".bufferView") && e == gltf::json::validation::Error::Missing);
        if !(bounds || ours) {
            problems.push(format!("{path} ({e})"));
        }
    });
    if !problems.is_empty() {
        let more = if problems.len() > 3 {
            format!(" and {} more", problems.len() - 3)
        } else {
            String::new()
        };
        return Err(err(format!(
            "invalid glTF: {}{more}",
            problems[..problems.len().min(3)].join("; ")
        )));
    }

    let mut info = ModelInfo {
        file: main.to_string(),
        format: if is_glb { "glb" } else { "gltf" }.into(),
        generator: json.asset.generator.clone(),
        extensions_used: json.extensions_used.clone(),
        extensions_required: json.extensions_required.clone(),
        meshes: json.meshes.len(),
        nodes: json.nodes.len(),
        skins: json.skins.len(),
        animations: json.animations.len(),
    };
    info.extensions_used.sort();
    let mut warnings = Vec::new();

    let mut buffers = load_buffers(doc, blob.as_deref(), files, main)?;
    meshopt::decode_views(doc, &mut buffers, main)?;
    let mut root = document.into_json();
    draco::decode_primitives(&mut root, &mut buffers, MAX_ELEMENTS, main)?;
    quantized::dequantize(&mut root, &mut buffers, MAX_ELEMENTS, main)?;
    let document = gltf::Document::from_json_without_validation(root);
    let doc = &document;
    let mut loader = Loader {
        main,
        doc,
        buffers: &buffers,
        files,
        mesh: Mesh::default(),
        warnings: &mut warnings,
        materials: HashMap::new(),
        images: HashMap::new(),
        skipped_modes: Vec::new(),
        instances: Vec::new(),
    };
    loader.flatten()?;
    let instances = std::mem::take(&mut loader.instances);
    let mut image_of: Vec<(usize, usize)> = loader.images.iter().map(|(&g, &m)| (m, g)).collect();
    image_of.sort();
    let mut mesh = loader.mesh;

    if mesh.triangles.is_empty() {
        return Err(err(
            "no triangles: the default scene has no triangle meshes".into()
        ));
    }
    let degenerate = (0..mesh.triangle_count())
        .filter(|&t| mesh.triangle_area(t) == 0.0)
        .count();
    if degenerate == mesh.triangle_count() {
        return Err(err(format!(
            "all {degenerate} triangles are degenerate (zero area)"
        )));
    }
    if degenerate > 0 {
        warnings.push(format!(
            "{degenerate} of {} triangles are degenerate (zero area)",
            mesh.triangle_count()
        ));
    }
    if !mesh.has_uvs {
        warnings.push("no texture coordinates (TEXCOORD_0): the texture cannot be stylized".into());
    } else if mesh.images.is_empty() {
        warnings.push("no base-colour texture: only material colours are kept".into());
    }
    if info.skins > 0 {
        warnings.push(
            "skinned: stylized in its bind pose; a GLB written from the file keeps the skin and \
             animations, joints moved with the warp"
                .into(),
        );
    }
    mesh.weld();
    let raw_json = match raw_json {
        Ok(v) => Some(v),
        Err(e) => {
            warnings.push(format!(
                "the file's JSON cannot be kept for export ({e}): an output is rebuilt from the mesh"
            ));
            None
        }
    };
    let source = raw_json.map(|raw_json| {
        Source::new(
            main,
            raw_json,
            document.clone(),
            buffers,
            instances,
            image_of.iter().map(|&(m, g)| (g, &mesh.images[m])).collect(),
            files,
            &mut warnings,
        )
    });
    Ok(LoadedModel {
        mesh,
        info,
        warnings,
        source,
    })
}

/// The file's JSON as written (a GLB's JSON chunk), kept so that export writes back what the
/// typed document does not model (unknown extensions, extras everywhere).
fn raw_json(bytes: &[u8], is_glb: bool) -> Result<serde_json::Value, String> {
    let json = if is_glb {
        let len = bytes
            .get(12..16)
            .and_then(|b| b.try_into().ok())
            .map(u32::from_le_bytes)
            .ok_or("corrupt or truncated GLB: no JSON chunk")? as usize;
        20usize
            .checked_add(len)
            .and_then(|end| bytes.get(20..end))
            .ok_or("corrupt or truncated GLB: the JSON chunk is cut short")?
    } else {
        bytes
    };
    serde_json::from_slice(json).map_err(|e| format!("not valid glTF JSON ({e})"))
}

/// The problem with a glTF whose asset.version has a major version other than 2, if it has.
fn other_major_version(version: &str) -> Option<String> {
    let major = version.trim().split('.').next().unwrap_or("");
    (major != "2").then(|| {
        format!(
            "glTF {version} is not supported (asset.version is \"{version}\"): this tool reads glTF 2.0; \
             convert the model to glTF 2.0 first"
        )
    })
}

/// For a file the 2.0 parser refused: the version problem, when it is a glTF 1.0 (or other
/// non-2.x) file.
fn probe_version(bytes: &[u8], is_glb: bool) -> Option<String> {
    let json = if is_glb {
        let version = u32::from_le_bytes(bytes.get(4..8)?.try_into().ok()?);
        if version == 1 {
            return Some(
                "glTF 1.0 binary (GLB version 1) is not supported: this tool reads glTF 2.0; \
                 convert the model to glTF 2.0 first"
                    .into(),
            );
        }
        let len = u32::from_le_bytes(bytes.get(12..16)?.try_into().ok()?) as usize;
        bytes.get(20..20usize.checked_add(len)?)?
    } else {
        bytes
    };
    #[derive(serde::Deserialize)]
    struct Probe {
        asset: ProbeAsset,
    }
    #[derive(serde::Deserialize)]
    struct ProbeAsset {
        version: serde_json::Value,
    }
    let probe: Probe = serde_json::from_slice(json).ok()?;
    let version = match probe.asset.version {
        serde_json::Value::String(s) => s,
        other => other.to_string(),
    };
    other_major_version(&version)
}

fn hint_for_extensions(exts: &[&str]) -> &'static str {
    if exts
        .iter()
        .any(|e| matches!(*e, "KHR_texture_basisu" | "EXT_texture_webp"))
    {
        " (compressed textures: re-export with PNG or JPEG textures)"
    } else {
        ""
    }
}

fn describe_gltf_error(e: &gltf::Error) -> String {
    match e {
        gltf::Error::Binary(b) => {
            use gltf::binary::Error as E;
            let what = match b {
                E::Length { length, length_read } => {
                    format!("the header declares {length} bytes, the file has {length_read}")
                }
                E::ChunkLength {
                    ty,
                    length,
                    length_read,
                } => {
                    format!("the {ty:?} chunk declares {length} bytes, {length_read} are present")
                }
                E::Version(v) => format!("GLB version {v}, expected 2"),
                E::Magic(m) => format!("bad magic {m:?}"),
                E::ChunkType(t) => format!("unexpected {t:?} chunk"),
                E::UnknownChunkType(t) => format!("unknown chunk type {t:?}"),
                E::Io(e) => e.to_string(),
            };
            format!("corrupt or truncated GLB: {what}")
        }
        gltf::Error::Deserialize(d) => format!("not valid glTF JSON ({d})"),
        gltf::Error::Validation(v) => format!("invalid glTF: {v:?}"),
        other => format!("{other}"),
    }
}

/// Buffer bytes per glTF buffer index, each checked against its declared byteLength.
fn load_buffers(
    doc: &gltf::Document,
    blob: Option<&[u8]>,
    files: &FileSet,
    main: &str,
) -> Result<Vec<Vec<u8>>, LoadError> {
    let mut out = Vec::new();
    for buffer in doc.buffers() {
        if meshopt::is_fallback(&buffer) {
            out.push(fallback_buffer(doc, &buffer, main)?);
            continue;
        }
        let data: Vec<u8> = match buffer.source() {
            gltf::buffer::Source::Bin => blob
                .ok_or_else(|| {
                    LoadError::new(main, "buffer 0 refers to the GLB binary chunk, which is missing")
                })?
                .to_vec(),
            gltf::buffer::Source::Uri(uri) => fetch_uri(files, main, uri, "buffer")?,
        };
        if data.len() < buffer.length() {
            return Err(LoadError::new(
                main,
                format!(
                    "buffer {} is truncated: {} bytes declared, {} present",
                    buffer.index(),
                    buffer.length(),
                    data.len()
                ),
            ));
        }
        out.push(data);
    }
    for view in doc.views() {
        let len = out.get(view.buffer().index()).map_or(0, |b| b.len());
        if view
            .offset()
            .checked_add(view.length())
            .is_none_or(|end| end > len)
        {
            return Err(LoadError::new(
                main,
                format!(
                    "bufferView {} lies outside its buffer ({} bytes)",
                    view.index(),
                    len
                ),
            ));
        }
    }
    Ok(out)
}

/// Zeros for an EXT_meshopt_compression fallback buffer, as far as its views reach: the meshopt
/// decoder writes the views' contents into it.
fn fallback_buffer(doc: &gltf::Document, buffer: &gltf::Buffer, main: &str) -> Result<Vec<u8>, LoadError> {
    let mut len = 0;
    for view in doc.views().filter(|v| v.buffer().index() == buffer.index()) {
        match view.offset().checked_add(view.length()) {
            Some(end) if end <= buffer.length() => len = len.max(end),
            _ => {
                return Err(LoadError::new(
                    main,
                    format!(
                        "bufferView {} lies outside its buffer ({} bytes)",
                        view.index(),
                        buffer.length()
                    ),
                ))
            }
        }
    }
    if len > meshopt::MAX_FALLBACK_BYTES {
        return Err(LoadError::new(
            main,
            format!(
                "buffer {} would decode to {len} bytes of geometry, over the limit of {} MiB",
                buffer.index(),
                meshopt::MAX_FALLBACK_BYTES >> 20
            ),
        ));
    }
    Ok(vec![0; len])
}

/// Bytes of a data: URI or of an external file (errors name the missing file).
pub(super) fn fetch_uri(files: &FileSet, main: &str, uri: &str, what: &str) -> Result<Vec<u8>, LoadError> {
    if let Some(rest) = uri.strip_prefix("data:") {
        let (meta, payload) = rest
            .split_once(',')
            .ok_or_else(|| LoadError::new(main, format!("{what} has a malformed data: URI")))?;
        if !meta.ends_with(";base64") {
            return Ok(percent_encoding::percent_decode_str(payload).collect());
        }
        use base64::Engine;
        return base64::engine::general_purpose::STANDARD
            .decode(payload.trim())
            .map_err(|e| LoadError::new(main, format!("{what} data: URI is not valid base64 ({e})")));
    }
    match files.resolve(main, uri) {
        Resolved::Found(b) => Ok(b.into_owned()),
        Resolved::Missing(path) => Err(LoadError::new(
            main,
            format!("{what} '{path}' is missing: drop or place it next to the model (it is referenced as '{uri}')"),
        )),
    }
}

struct Loader<'a> {
    main: &'a str,
    doc: &'a gltf::Document,
    buffers: &'a [Vec<u8>],
    files: &'a FileSet,
    mesh: Mesh,
    warnings: &'a mut Vec<String>,
    /// glTF material index (None = default material) -> Mesh material index.
    materials: HashMap<Option<usize>, usize>,
    /// glTF image index -> Mesh image index.
    images: HashMap<usize, usize>,
    skipped_modes: Vec<String>,
    /// Where each `Mesh` primitive came from, in order.
    instances: Vec<Instance>,
}

impl<'a> Loader<'a> {
    fn err(&self, p: impl Into<String>) -> LoadError {
        LoadError::new(self.main, p)
    }

    fn flatten(&mut self) -> Result<(), LoadError> {
        let doc = self.doc;
        let world = world_transforms(doc).map_err(|p| self.err(p))?;
        let roots: Vec<gltf::Node> = match doc.default_scene().or_else(|| doc.scenes().next()) {
            Some(scene) => scene.nodes().collect(),
            // No scene: glTF allows it; show every node that is nobody's child.
            None => {
                let mut is_child = vec![false; doc.nodes().len()];
                for n in doc.nodes() {
                    for c in n.children() {
                        is_child[c.index()] = true;
                    }
                }
                doc.nodes().filter(|n| !is_child[n.index()]).collect()
            }
        };
        let mut stack: Vec<(gltf::Node, usize)> = roots.into_iter().map(|n| (n, 0)).collect();
        while let Some((node, depth)) = stack.pop() {
            if depth > MAX_DEPTH {
                return Err(self.err(format!("node graph deeper than {MAX_DEPTH} levels (a cycle?)")));
            }
            if let Some(mesh) = node.mesh() {
                let skin = node.skin().map(|s| self.skin_matrices(&s, &world)).transpose()?;
                let transform = world[node.index()];
                for prim in mesh.primitives() {
                    self.add_primitive(&mesh, &prim, transform, skin.as_deref(), node.index())?;
                }
            }
            for child in node.children() {
                stack.push((child, depth + 1));
            }
        }
        if !self.skipped_modes.is_empty() {
            self.skipped_modes.sort();
            self.skipped_modes.dedup();
            self.warnings.push(format!(
                "skipped primitives that are not triangles ({})",
                self.skipped_modes.join(", ")
            ));
        }
        Ok(())
    }

    /// jointWorld_j * inverseBind_j for each joint of `skin` (the nodes' default transforms).
    fn skin_matrices(&self, skin: &gltf::Skin, world: &[Mat4]) -> Result<Vec<Mat4>, LoadError> {
        let joints: Vec<usize> = skin.joints().map(|j| j.index()).collect();
        let ibms: Vec<Mat4> = match skin.inverse_bind_matrices() {
            Some(acc) => {
                self.check_accessor(&acc, "inverseBindMatrices")?;
                let reader = skin.reader(|b| self.buffers.get(b.index()).map(|v| v.as_slice()));
                reader
                    .read_inverse_bind_matrices()
                    .ok_or_else(|| self.err("skin inverseBindMatrices could not be read"))?
                    .map(|m| Mat4::from_cols_array_2d(&m))
                    .collect()
            }
            None => vec![Mat4::IDENTITY; joints.len()],
        };
        if ibms.len() < joints.len() {
            return Err(self.err(format!(
                "skin has {} joints but {} inverse bind matrices",
                joints.len(),
                ibms.len()
            )));
        }
        Ok(joints
            .iter()
            .zip(&ibms)
            .map(|(&j, ibm)| world[j] * *ibm)
            .collect())
    }

    /// Bounds- and type-checks an accessor before the reader touches it (the gltf crate's
    /// readers assume the spec's component types and hit `unreachable!` on others).
    fn check_accessor(&self, acc: &gltf::Accessor, what: &str) -> Result<(), LoadError> {
        use gltf::accessor::{DataType as T, Dimensions as D};
        let (types, dims): (&[T], D) = match what {
            "POSITION" | "NORMAL" => (&[T::F32], D::Vec3),
            "TEXCOORD" => (&[T::F32, T::U8, T::U16], D::Vec2),
            "indices" => (&[T::U8, T::U16, T::U32], D::Scalar),
            "JOINTS" => (&[T::U8, T::U16], D::Vec4),
            "WEIGHTS" => (&[T::F32, T::U8, T::U16], D::Vec4),
            _ => (&[T::F32], D::Mat4), // inverseBindMatrices
        };
        if !types.contains(&acc.data_type()) || acc.dimensions() != dims {
            return Err(self.err(format!(
                "accessor {} ({what}) is {:?} {:?}; glTF requires {dims:?} of {types:?}",
                acc.index(),
                acc.dimensions(),
                acc.data_type()
            )));
        }
        self.check_accessor_range(acc, what)
    }

    fn check_accessor_range(&self, acc: &gltf::Accessor, what: &str) -> Result<(), LoadError> {
        if acc.count() == 0 {
            return Err(self.err(format!("accessor {} ({what}) has count 0", acc.index())));
        }
        if acc.count() > MAX_ELEMENTS {
            return Err(self.err(format!(
                "accessor {} ({what}) declares {} elements, over the limit of {MAX_ELEMENTS}",
                acc.index(),
                acc.count()
            )));
        }
        if acc.sparse().is_some() {
            return Err(self.err(format!(
                "accessor {} ({what}) is sparse, which is not supported",
                acc.index()
            )));
        }
        let Some(view) = acc.view() else {
            return Err(self.err(format!("accessor {} ({what}) has no bufferView", acc.index())));
        };
        let elem = acc.size();
        let stride = view.stride().unwrap_or(elem);
        if stride < elem {
            return Err(self.err(format!(
                "accessor {} ({what}) has a byteStride smaller than its element",
                acc.index()
            )));
        }
        let end = (acc.count() - 1)
            .checked_mul(stride)
            .and_then(|x| x.checked_add(acc.offset() + elem));
        if end.is_none_or(|end| end > view.length()) {
            return Err(self.err(format!(
                "accessor {} ({what}) reads past the end of bufferView {} ({} elements of {elem} bytes)",
                acc.index(),
                view.index(),
                acc.count()
            )));
        }
        Ok(())
    }

    fn add_primitive(
        &mut self,
        gmesh: &gltf::Mesh,
        prim: &gltf::Primitive,
        transform: Mat4,
        skin: Option<&[Mat4]>,
        node: usize,
    ) -> Result<(), LoadError> {
        let mode = prim.mode();
        if !matches!(mode, Mode::Triangles | Mode::TriangleStrip | Mode::TriangleFan) {
            self.skipped_modes.push(format!("{mode:?}"));
            return Ok(());
        }
        let name = gmesh
            .name()
            .map(str::to_string)
            .unwrap_or_else(|| format!("mesh{}", gmesh.index()));
        let pos_acc = prim
            .get(&gltf::Semantic::Positions)
            .ok_or_else(|| self.err(format!("mesh '{name}' has no POSITION")))?;
        self.check_accessor(&pos_acc, "POSITION")?;
        let buffers = self.buffers;
        let reader = prim.reader(|b| buffers.get(b.index()).map(|v| v.as_slice()));
        let mut positions: Vec<Vec3> = reader
            .read_positions()
            .ok_or_else(|| self.err(format!("mesh '{name}': POSITION must be float VEC3")))?
            .map(Vec3::from)
            .collect();
        let n = positions.len();
        if self.mesh.positions.len() + n > MAX_ELEMENTS {
            return Err(self.err(format!("the scene has more than {MAX_ELEMENTS} vertices")));
        }
        let bad = positions.iter().filter(|p| !p.is_finite()).count();
        if bad > 0 {
            return Err(self.err(format!(
                "mesh '{name}' has {bad} of {n} positions that are NaN or infinite"
            )));
        }
        let mut normals: Option<Vec<Vec3>> = match prim.get(&gltf::Semantic::Normals) {
            Some(acc) => {
                self.check_accessor(&acc, "NORMAL")?;
                reader.read_normals().map(|it| it.map(Vec3::from).collect())
            }
            None => None,
        };
        if normals
            .as_ref()
            .is_some_and(|v: &Vec<Vec3>| v.len() != n || v.iter().any(|p| !p.is_finite()))
        {
            self.warnings
                .push(format!("mesh '{name}': NORMAL unusable, recomputed"));
            normals = None;
        }

        // Base-colour texture coordinates: the set the texture names (KHR_texture_transform may
        // override it), 0 otherwise.
        let material = prim.material();
        let tex_info = material.pbr_metallic_roughness().base_color_texture();
        let transform_uv = tex_info.as_ref().and_then(|t| t.texture_transform());
        let uv_set = transform_uv
            .as_ref()
            .and_then(|t| t.tex_coord())
            .or_else(|| tex_info.as_ref().map(|t| t.tex_coord()))
            .unwrap_or(0);
        let mut uvs: Option<Vec<Vec2>> = match prim.get(&gltf::Semantic::TexCoords(uv_set)) {
            Some(acc) => {
                self.check_accessor(&acc, "TEXCOORD")?;
                reader
                    .read_tex_coords(uv_set)
                    .map(|it| it.into_f32().map(Vec2::from).collect())
            }
            None => None,
        };
        if uvs
            .as_ref()
            .is_some_and(|v| v.len() != n || v.iter().any(|p| !p.is_finite()))
        {
            self.warnings
                .push(format!("mesh '{name}': TEXCOORD_{uv_set} unusable, ignored"));
            uvs = None;
        }
        if let (Some(uvs), Some(t)) = (uvs.as_mut(), transform_uv) {
            let (o, r, s) = (Vec2::from(t.offset()), t.rotation(), Vec2::from(t.scale()));
            let (sin, cos) = r.sin_cos();
            // KHR_texture_transform: uv' = T * R * S * uv, R = [cos sin; -sin cos].
            for uv in uvs.iter_mut() {
                let sc = *uv * s;
                *uv = Vec2::new(cos * sc.x + sin * sc.y, -sin * sc.x + cos * sc.y) + o;
            }
        }

        let indices: Vec<u32> = match prim.indices() {
            Some(acc) => {
                self.check_accessor(&acc, "indices")?;
                reader
                    .read_indices()
                    .ok_or_else(|| self.err(format!("mesh '{name}': indices could not be read")))?
                    .into_u32()
                    .collect()
            }
            None => (0..n as u32).collect(),
        };
        if let Some(&bad) = indices.iter().find(|&&i| i as usize >= n) {
            return Err(self.err(format!(
                "mesh '{name}': index {bad} is out of range ({n} vertices)"
            )));
        }
        let mut tris = to_triangles(mode, &indices);

        // Bake the transform. Skinned: v' = sum_j w_j (jointWorld_j * IBM_j) v, ignoring the
        // node's own transform as glTF specifies.
        let per_vertex: Option<Vec<Mat4>> = match skin {
            Some(joint_mats) => Some(self.blend_skin(prim, joint_mats, n, &name)?),
            None => None,
        };
        let mut flips = transform.determinant() < 0.0;
        for (k, p) in positions.iter_mut().enumerate() {
            let m = per_vertex.as_ref().map_or(transform, |v| v[k]);
            *p = m.transform_point3(*p);
        }
        if let Some(normals) = normals.as_mut() {
            for (k, nrm) in normals.iter_mut().enumerate() {
                let m = per_vertex.as_ref().map_or(transform, |v| v[k]);
                let normal_matrix = Mat3::from_mat4(m).inverse().transpose();
                *nrm = crate::mesh::unit_normal(normal_matrix * *nrm);
            }
        }
        if per_vertex.is_some() {
            flips = false;
        }
        if flips {
            // A mirroring transform turns counter-clockwise faces clockwise: restore the winding.
            for t in tris.iter_mut() {
                t.swap(1, 2);
            }
        }

        self.instances.push(Instance {
            node,
            mesh: gmesh.index(),
            primitive: prim.index(),
            world: transform,
            skin: per_vertex.clone(),
        });
        let material_index = self.material(&material)?;
        let base = self.mesh.positions.len() as u32;
        let first_triangle = self.mesh.triangles.len() as u32;
        let has_normals = normals.is_some();
        self.mesh.positions.extend(positions.iter().map(|p| p.to_array()));
        match normals {
            Some(v) => self.mesh.normals.extend(v.iter().map(|p| p.to_array())),
            None => self.mesh.normals.extend(std::iter::repeat_n([0.0; 3], n)),
        }
        let had_uvs_before = self.mesh.has_uvs || self.mesh.primitives.is_empty();
        match &uvs {
            Some(v) => self.mesh.uvs.extend(v.iter().map(|p| p.to_array())),
            None => self.mesh.uvs.extend(std::iter::repeat_n([0.0; 2], n)),
        }
        // The mesh has UVs when every primitive has them.
        self.mesh.has_uvs = had_uvs_before && uvs.is_some();
        self.mesh
            .triangles
            .extend(tris.iter().map(|t| t.map(|i| i + base)));
        let prim_tris = self.mesh.triangles.len() as u32 - first_triangle;
        if !has_normals {
            let vr = base as usize..base as usize + n;
            let tr = first_triangle as usize..self.mesh.triangles.len();
            self.mesh.compute_normals(vr, tr);
        }
        self.mesh.primitives.push(Primitive {
            name,
            first_vertex: base,
            vertex_count: n as u32,
            first_triangle,
            triangle_count: prim_tris,
            material: material_index,
        });
        Ok(())
    }

    fn blend_skin(
        &self,
        prim: &gltf::Primitive,
        joint_mats: &[Mat4],
        n: usize,
        name: &str,
    ) -> Result<Vec<Mat4>, LoadError> {
        let buffers = self.buffers;
        let reader = prim.reader(|b| buffers.get(b.index()).map(|v| v.as_slice()));
        let mut blended = vec![Mat4::ZERO; n];
        let mut total = vec![0.0f32; n];
        let mut set = 0;
        while let (Some(ja), Some(wa)) = (
            prim.get(&gltf::Semantic::Joints(set)),
            prim.get(&gltf::Semantic::Weights(set)),
        ) {
            self.check_accessor(&ja, "JOINTS")?;
            self.check_accessor(&wa, "WEIGHTS")?;
            let joints: Vec<[u16; 4]> = reader
                .read_joints(set)
                .ok_or_else(|| self.err(format!("mesh '{name}': JOINTS_{set} unreadable")))?
                .into_u16()
                .collect();
            let weights: Vec<[f32; 4]> = reader
                .read_weights(set)
                .ok_or_else(|| self.err(format!("mesh '{name}': WEIGHTS_{set} unreadable")))?
                .into_f32()
                .collect();
            for k in 0..n.min(joints.len()).min(weights.len()) {
                for c in 0..4 {
                    let (j, w) = (joints[k][c] as usize, weights[k][c]);
                    if w == 0.0 {
                        continue;
                    }
                    let m = joint_mats.get(j).ok_or_else(|| {
                        self.err(format!(
                            "mesh '{name}': joint index {j} out of range ({} joints)",
                            joint_mats.len()
                        ))
                    })?;
                    blended[k] += *m * w;
                    total[k] += w;
                }
            }
            set += 1;
        }
        if set == 0 {
            return Err(self.err(format!("mesh '{name}' is skinned but has no JOINTS_0/WEIGHTS_0")));
        }
        // Weights should sum to one; normalize those that do not (and keep unweighted vertices
        // where they are).
        for k in 0..n {
            blended[k] = if total[k] > 0.0 {
                blended[k] * (1.0 / total[k])
            } else {
                Mat4::IDENTITY
            };
        }
        Ok(blended)
    }

    fn material(&mut self, material: &gltf::Material) -> Result<usize, LoadError> {
        if let Some(&i) = self.materials.get(&material.index()) {
            return Ok(i);
        }
        let pbr = material.pbr_metallic_roughness();
        let texture = match pbr.base_color_texture() {
            Some(info) => {
                let tex = info.texture();
                let s = tex.sampler();
                let sampler = Sampler {
                    wrap_s: wrap(s.wrap_s()),
                    wrap_t: wrap(s.wrap_t()),
                    mag_filter: s.mag_filter().map(|f| f.as_gl_enum()),
                    min_filter: s.min_filter().map(|f| f.as_gl_enum()),
                };
                Some((self.image(&tex.source())?, sampler))
            }
            None => None,
        };
        let m = Material {
            name: material.name().unwrap_or_default().to_string(),
            base_color_factor: pbr.base_color_factor(),
            base_color_texture: texture,
            metallic_factor: pbr.metallic_factor(),
            roughness_factor: pbr.roughness_factor(),
            alpha_mode: match material.alpha_mode() {
                gltf::material::AlphaMode::Opaque => AlphaMode::Opaque,
                gltf::material::AlphaMode::Mask => AlphaMode::Mask,
                gltf::material::AlphaMode::Blend => AlphaMode::Blend,
            },
            alpha_cutoff: material.alpha_cutoff().unwrap_or(0.5),
            double_sided: material.double_sided(),
        };
        self.mesh.materials.push(m);
        let i = self.mesh.materials.len() - 1;
        self.materials.insert(material.index(), i);
        Ok(i)
    }

    fn image(&mut self, img: &gltf::Image) -> Result<usize, LoadError> {
        if let Some(&i) = self.images.get(&img.index()) {
            return Ok(i);
        }
        let what = format!("image {}", img.index());
        // Read the JSON directly: gltf's `Image::source` unwraps a missing uri or mimeType
        // (found by fuzzing: it panics on an image with neither uri nor bufferView).
        let json = &self.doc.as_json().images[img.index()];
        let (bytes, label) = match (&json.buffer_view, &json.uri) {
            (Some(v), _) => {
                let view = self.doc.views().nth(v.value()).ok_or_else(|| {
                    self.err(format!(
                        "{what} refers to bufferView {}, which does not exist",
                        v.value()
                    ))
                })?;
                let buf = &self.buffers[view.buffer().index()];
                (
                    buf[view.offset()..view.offset() + view.length()].to_vec(),
                    what.clone(),
                )
            }
            (None, Some(uri)) => {
                let label = if uri.starts_with("data:") {
                    what.clone()
                } else {
                    uri.to_string()
                };
                (fetch_uri(self.files, self.main, uri, "image")?, label)
            }
            (None, None) => return Err(self.err(format!("{what} has neither a uri nor a bufferView"))),
        };
        let name = img.name().map(str::to_string).unwrap_or(label.clone());
        let (image, notice) = images::decode(&bytes, &name).map_err(|p| self.err(format!("{label}: {p}")))?;
        if let Some(n) = notice {
            self.warnings.push(n);
        }
        self.mesh.images.push(image);
        let i = self.mesh.images.len() - 1;
        self.images.insert(img.index(), i);
        Ok(i)
    }
}

fn wrap(w: gltf::texture::WrappingMode) -> Wrap {
    match w {
        gltf::texture::WrappingMode::Repeat => Wrap::Repeat,
        gltf::texture::WrappingMode::MirroredRepeat => Wrap::MirroredRepeat,
        gltf::texture::WrappingMode::ClampToEdge => Wrap::ClampToEdge,
    }
}

/// Triangle lists from any triangle mode (strips alternate winding; fans pivot on vertex 0).
fn to_triangles(mode: Mode, idx: &[u32]) -> Vec<[u32; 3]> {
    match mode {
        Mode::Triangles => idx.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect(),
        Mode::TriangleStrip => (0..idx.len().saturating_sub(2))
            .map(|i| {
                if i % 2 == 0 {
                    [idx[i], idx[i + 1], idx[i + 2]]
                } else {
                    [idx[i + 1], idx[i], idx[i + 2]]
                }
            })
            .collect(),
        Mode::TriangleFan => (1..idx.len().saturating_sub(1))
            .map(|i| [idx[0], idx[i], idx[i + 1]])
            .collect(),
        _ => Vec::new(),
    }
}

/// World matrices of every node from the default (rest) transforms. Errors on cycles.
pub(super) fn world_transforms(doc: &gltf::Document) -> Result<Vec<Mat4>, String> {
    let count = doc.nodes().len();
    let mut parent = vec![None; count];
    for n in doc.nodes() {
        for c in n.children() {
            if parent[c.index()].is_some_and(|p| p != n.index()) {
                return Err(format!("node {} has more than one parent", c.index()));
            }
            parent[c.index()] = Some(n.index());
        }
    }
    let local: Vec<Mat4> = doc
        .nodes()
        .map(|n| Mat4::from_cols_array_2d(&n.transform().matrix()))
        .collect();
    let mut world: Vec<Option<Mat4>> = vec![None; count];
    for start in 0..count {
        let mut chain = vec![start];
        let mut cur = start;
        while let Some(p) = parent[cur] {
            if world[p].is_some() {
                break;
            }
            if chain.len() > count {
                return Err("the node graph has a cycle".into());
            }
            chain.push(p);
            cur = p;
        }
        for &i in chain.iter().rev() {
            if world[i].is_none() {
                let pw = parent[i].and_then(|p| world[p]).unwrap_or(Mat4::IDENTITY);
                world[i] = Some(pw * local[i]);
            }
        }
    }
    Ok(world.into_iter().map(|m| m.unwrap_or(Mat4::IDENTITY)).collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn strips_and_fans_become_triangle_lists() {
        assert_eq!(
            to_triangles(Mode::TriangleStrip, &[0, 1, 2, 3]),
            vec![[0, 1, 2], [2, 1, 3]]
        );
        assert_eq!(
            to_triangles(Mode::TriangleFan, &[0, 1, 2, 3]),
            vec![[0, 1, 2], [0, 2, 3]]
        );
        assert!(to_triangles(Mode::Triangles, &[0, 1]).is_empty());
    }
}
