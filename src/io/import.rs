use super::{FileSet, LoadError};
use crate::mesh::Mesh;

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
}

/// Loads the glTF or GLB `main` (a path in `files`) into a flattened `Mesh`.
pub fn load(files: &FileSet, main: &str) -> Result<LoadedModel, LoadError> {
    Err(LoadError::new(
        main,
        format!("loader not written yet ({} files)", files.names().count()),
    ))
}
