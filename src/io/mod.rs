//! glTF/GLB bytes <-> `Mesh`, and images.
//!
//! Owns everything that knows glTF: accessors, buffer views, node graphs, URIs. Works from byte
//! slices and a `FileSet` of named companion files, so the same code runs natively (the file's
//! folder) and in the page (the dropped files). May not touch the GPU.

mod draco;
mod edit;
mod export;
mod files;
mod images;
mod import;
mod meshopt;
mod quantized;
mod synthetic;

pub use edit::{export_model, export_source, Source};
pub use export::export_glb;
pub use files::FileSet;
pub use images::{decode_image, encode_png};
#[cfg(not(target_arch = "wasm32"))]
pub use import::load_path;
pub use import::{load, load_bytes, LoadedModel, ModelInfo};

/// A bad input: which file, and what is wrong with it, in words a user can act on.
#[derive(Debug, Clone, PartialEq)]
pub struct LoadError {
    pub file: String,
    pub problem: String,
}

impl LoadError {
    pub fn new(file: impl Into<String>, problem: impl Into<String>) -> Self {
        LoadError {
            file: file.into(),
            problem: problem.into(),
        }
    }
}

impl std::fmt::Display for LoadError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}: {}", self.file, self.problem)
    }
}

impl std::error::Error for LoadError {}
