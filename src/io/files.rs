//! The set of named files a glTF's external URIs resolve against.
//!
//! Natively that is the main file's folder; in the page, the files (and folders) the user
//! dropped together. URIs are percent-decoded and resolved relative to the main file; when that
//! path is not among the files, a file with the same base name is taken if exactly one exists
//! (drops flatten folders, and exporters write `Textures/x.png` next to files that lie flat).

use std::collections::BTreeMap;

#[derive(Clone, Debug, Default)]
pub struct FileSet {
    /// Normalized relative path ("Textures/colormap.png") -> bytes.
    files: BTreeMap<String, Vec<u8>>,
    /// Natively: a folder to read missing names from.
    #[cfg(not(target_arch = "wasm32"))]
    folder: Option<std::path::PathBuf>,
}

/// What `FileSet::resolve` found for a URI.
pub enum Resolved<'a> {
    Found(std::borrow::Cow<'a, [u8]>),
    /// The decoded path that was looked for.
    Missing(String),
}

impl FileSet {
    pub fn new() -> Self {
        Self::default()
    }

    /// Natively, names not added explicitly are read from `folder` on demand.
    #[cfg(not(target_arch = "wasm32"))]
    pub fn from_folder(folder: impl Into<std::path::PathBuf>) -> Self {
        FileSet {
            files: BTreeMap::new(),
            folder: Some(folder.into()),
        }
    }

    /// Adds a file under its (relative) path, as a drop or picker gives it.
    pub fn insert(&mut self, path: &str, bytes: Vec<u8>) {
        self.files.insert(normalize(path), bytes);
    }

    pub fn names(&self) -> impl Iterator<Item = &str> {
        self.files.keys().map(|s| s.as_str())
    }

    pub fn get(&self, path: &str) -> Option<&[u8]> {
        self.files.get(&normalize(path)).map(|v| v.as_slice())
    }

    /// Looks up `uri` as referenced from the file `from` (a path in this set).
    pub fn resolve(&self, from: &str, uri: &str) -> Resolved<'_> {
        let decoded = percent_encoding::percent_decode_str(uri)
            .decode_utf8_lossy()
            .into_owned();
        let base = match normalize(from).rsplit_once('/') {
            Some((dir, _)) => format!("{dir}/"),
            None => String::new(),
        };
        let wanted = normalize(&format!("{base}{decoded}"));
        if let Some(b) = self
            .files
            .get(&wanted)
            .or_else(|| self.files.get(&normalize(&decoded)))
        {
            return Resolved::Found(b.as_slice().into());
        }
        #[cfg(not(target_arch = "wasm32"))]
        if let Some(folder) = &self.folder {
            // Only relative paths inside the folder (no "..", no absolute paths from a file).
            if !wanted.starts_with("../") && !decoded.starts_with('/') {
                if let Ok(bytes) = std::fs::read(folder.join(&wanted)) {
                    return Resolved::Found(bytes.into());
                }
            }
        }
        let name = basename(&decoded);
        let mut same_name = self
            .files
            .iter()
            .filter(|(k, _)| basename(k).eq_ignore_ascii_case(name));
        if let (Some((_, b)), None) = (same_name.next(), same_name.next()) {
            return Resolved::Found(b.as_slice().into());
        }
        Resolved::Missing(wanted)
    }
}

fn basename(path: &str) -> &str {
    path.rsplit(['/', '\\']).next().unwrap_or(path)
}

/// "./a\\b/../c.png" -> "a/c.png"; leading ".." kept (it cannot resolve inside a drop).
fn normalize(path: &str) -> String {
    let mut parts: Vec<&str> = Vec::new();
    for p in path.split(['/', '\\']) {
        match p {
            "" | "." => {}
            ".." => {
                if matches!(parts.last(), Some(&last) if last != "..") {
                    parts.pop();
                } else {
                    parts.push("..");
                }
            }
            _ => parts.push(p),
        }
    }
    parts.join("/")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn resolves_relative_percent_encoded_and_by_basename() {
        let mut fs = FileSet::new();
        fs.insert("Duck/Duck0.bin", vec![1]);
        fs.insert("Duck/My Tex.png", vec![2]);
        fs.insert("colormap.png", vec![3]);
        let found = |r: Resolved| match r {
            Resolved::Found(b) => Some(b[0]),
            Resolved::Missing(_) => None,
        };
        assert_eq!(found(fs.resolve("Duck/Duck.gltf", "Duck0.bin")), Some(1));
        assert_eq!(found(fs.resolve("Duck/Duck.gltf", "./My%20Tex.png")), Some(2));
        assert_eq!(found(fs.resolve("truck.glb", "Textures/colormap.png")), Some(3));
        match fs.resolve("Duck/Duck.gltf", "missing/x.bin") {
            Resolved::Missing(p) => assert_eq!(p, "Duck/missing/x.bin"),
            Resolved::Found(_) => panic!("resolved a file that is not there"),
        }
    }

    #[test]
    fn normalize_collapses_dots() {
        assert_eq!(normalize("./a\\b/../c.png"), "a/c.png");
        assert_eq!(normalize("../x"), "../x");
    }
}
