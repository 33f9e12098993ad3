//! Where the native build finds the style network's weights folder, so the CLI works from any
//! working folder. Owns the search order and its "missing" message; reading the files is
//! `weights::StyleWeights::load_dir`'s. The page fetches its weights from the served folder and
//! never comes here.
//!
//! The order, first match wins (a folder matches when it holds both files):
//! 1. `$STYLENET_WEIGHTS` when set, and then only it: an explicit choice is not second-guessed.
//! 2. `weights/` in the working folder (the repo root, where the README's commands run).
//! 3. `weights/` beside the executable and in its ancestors up to the first folder holding a
//!    `Cargo.toml` (a source tree: `target/release/stylenet` finds the tree's `weights/`); an
//!    executable outside a source tree looks beside itself only.
//! 4. The user's data folder: `$XDG_DATA_HOME/stylenet/weights`, else
//!    `~/.local/share/stylenet/weights`; on macOS `~/Library/Application Support/stylenet/weights`,
//!    on Windows `%APPDATA%\stylenet\weights` (`tools/weights.sh --user` writes there).

use super::weights::{WeightsError, MAKE_COMMAND, PREDICT_FILE, TRANSFORM_FILE};
use std::path::{Path, PathBuf};

/// One folder the search looks in, and why it is on the list (said in the "missing" message).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Place {
    pub folder: PathBuf,
    pub why: &'static str,
}

/// What the search depends on, gathered from the process (`from_env`) or given by a test.
#[derive(Debug, Clone, Default)]
pub struct SearchInputs {
    /// `$STYLENET_WEIGHTS`.
    pub explicit: Option<PathBuf>,
    /// The working folder (None: a relative `weights`).
    pub working: Option<PathBuf>,
    /// The executable's path (`std::env::current_exe`, links resolved).
    pub executable: Option<PathBuf>,
    /// The user's data folder (`~/.local/share` or its platform equivalent).
    pub data_home: Option<PathBuf>,
}

impl SearchInputs {
    pub fn from_env() -> Self {
        SearchInputs {
            explicit: std::env::var_os("STYLENET_WEIGHTS")
                .filter(|v| !v.is_empty())
                .map(PathBuf::from),
            working: std::env::current_dir().ok(),
            executable: std::env::current_exe()
                .ok()
                .map(|p| std::fs::canonicalize(&p).unwrap_or(p)),
            data_home: data_home(),
        }
    }

    /// The folders to look in, in order, without repeats.
    pub fn places(&self) -> Vec<Place> {
        if let Some(dir) = &self.explicit {
            return vec![Place {
                folder: dir.clone(),
                why: "STYLENET_WEIGHTS",
            }];
        }
        let mut places = vec![Place {
            folder: self.working.as_deref().unwrap_or(Path::new("")).join("weights"),
            why: "the working folder",
        }];
        if let Some(bin) = self.executable.as_deref().and_then(Path::parent) {
            let tree = bin.ancestors().find(|a| a.join("Cargo.toml").is_file());
            for a in bin.ancestors() {
                places.push(Place {
                    folder: a.join("weights"),
                    why: if tree == Some(a) {
                        "the source tree of the executable"
                    } else if a == bin {
                        "beside the executable"
                    } else {
                        "above the executable"
                    },
                });
                if tree.is_none_or(|t| t == a) {
                    break;
                }
            }
        }
        if let Some(data) = &self.data_home {
            places.push(Place {
                folder: data.join("stylenet").join("weights"),
                why: "the user data folder",
            });
        }
        // The working folder is often the source tree itself: list each folder once.
        let mut seen = Vec::new();
        places.retain(|p| {
            let key = std::fs::canonicalize(&p.folder).unwrap_or_else(|_| p.folder.clone());
            let new = !seen.contains(&key);
            seen.push(key);
            new
        });
        places
    }

    /// The first place holding both files; else an error naming every place looked in and the
    /// command that makes them.
    pub fn find(&self) -> Result<PathBuf, WeightsError> {
        let places = self.places();
        let complete = |d: &Path| d.join(PREDICT_FILE).is_file() && d.join(TRANSFORM_FILE).is_file();
        if let Some(p) = places.iter().find(|p| complete(&p.folder)) {
            return Ok(p.folder.clone());
        }
        if self.explicit.is_some() {
            // The one folder asked for: load_dir names the file that is not there.
            return Ok(places[0].folder.clone());
        }
        let looked: Vec<String> = places
            .iter()
            .map(|p| format!("{} ({})", p.folder.display(), p.why))
            .collect();
        Err(WeightsError {
            file: PREDICT_FILE.to_string(),
            problem: format!(
                "missing: the style network's weights are in none of {}; make them with {MAKE_COMMAND} in the stylenet source tree (--user puts them in the user data folder), or set STYLENET_WEIGHTS to the folder that has them",
                looked.join(", ")
            ),
        })
    }
}

/// The base of the user data folder, per platform (what the `dirs` crate calls `data_dir`).
fn data_home() -> Option<PathBuf> {
    let absolute = |v: std::ffi::OsString| Some(PathBuf::from(v)).filter(|p| p.is_absolute());
    let home = || std::env::var_os("HOME").and_then(absolute);
    if cfg!(windows) {
        std::env::var_os("APPDATA").and_then(absolute)
    } else if cfg!(target_vendor = "apple") {
        home().map(|h| h.join("Library/Application Support"))
    } else {
        std::env::var_os("XDG_DATA_HOME")
            .and_then(absolute)
            .or_else(|| home().map(|h| h.join(".local/share")))
    }
}
