//! The crate's error: whose fault a failure is. Bad input (a file, or a value in one, that
//! cannot be used), usage (options that cannot be honoured), or the GPU (no adapter, a device
//! failure, a cancelled run). The CLI's exit status comes from the kind (DESIGN.md section 6:
//! 1, 2, 3), the page's `error.kind` too; `GpuError` stays the GPU layer's own error.

use crate::gpu::GpuError;
use crate::io::LoadError;

#[derive(Debug, Clone, PartialEq)]
pub enum Error {
    /// Bad input (exit 1): `file` names it where the code that found the problem knows it;
    /// callers that do know it add it with `Error::in_file`.
    Input { file: Option<String>, problem: String },
    /// Options out of range or in conflict (exit 2).
    Usage(String),
    /// No usable GPU, a device or kernel failure, or a cancelled run (exit 3).
    Gpu(GpuError),
}

impl Error {
    /// Bad input whose file the caller names (`in_file`).
    pub fn input(problem: impl Into<String>) -> Self {
        Error::Input {
            file: None,
            problem: problem.into(),
        }
    }

    /// Bad input in `file`.
    pub fn file(file: impl Into<String>, problem: impl Into<String>) -> Self {
        Error::Input {
            file: Some(file.into()),
            problem: problem.into(),
        }
    }

    pub fn usage(message: impl Into<String>) -> Self {
        Error::Usage(message.into())
    }

    /// Names `file` as the input at fault, unless a file is named already; other kinds pass.
    pub fn in_file(self, file: &str) -> Self {
        match self {
            Error::Input { file: None, problem } => Error::file(file, problem),
            e => e,
        }
    }

    /// The CLI's exit status for this error.
    pub fn exit_code(&self) -> u8 {
        match self {
            Error::Input { .. } => 1,
            Error::Usage(_) => 2,
            Error::Gpu(_) => 3,
        }
    }

    /// The kind as the page sees it (`error.kind`): "input", "usage", "gpu" or "cancelled".
    pub fn kind(&self) -> &'static str {
        match self {
            Error::Input { .. } => "input",
            Error::Usage(_) => "usage",
            Error::Gpu(GpuError::Cancelled) => "cancelled",
            Error::Gpu(_) => "gpu",
        }
    }

    pub fn is_cancelled(&self) -> bool {
        matches!(self, Error::Gpu(GpuError::Cancelled))
    }
}

impl std::fmt::Display for Error {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Error::Input {
                file: Some(file),
                problem,
            } => write!(f, "{file}: {problem}"),
            Error::Input { file: None, problem } => f.write_str(problem),
            Error::Usage(m) => f.write_str(m),
            Error::Gpu(e) => e.fmt(f),
        }
    }
}

impl std::error::Error for Error {
    fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
        match self {
            Error::Gpu(e) => Some(e),
            _ => None,
        }
    }
}

impl From<GpuError> for Error {
    fn from(e: GpuError) -> Self {
        Error::Gpu(e)
    }
}

impl From<LoadError> for Error {
    fn from(e: LoadError) -> Self {
        Error::file(e.file, e.problem)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn exit_codes_and_kinds_follow_the_variant() {
        let input = Error::input("no triangles").in_file("a.glb");
        assert_eq!((input.exit_code(), input.kind()), (1, "input"));
        assert_eq!(input.to_string(), "a.glb: no triangles");
        // A file named where the problem was found is kept.
        assert_eq!(input.clone().in_file("b.glb"), input);
        assert_eq!(Error::usage("--views 0").exit_code(), 2);
        let gpu = Error::from(GpuError::NoAdapter("none".into()));
        assert_eq!((gpu.exit_code(), gpu.kind()), (3, "gpu"));
        assert_eq!(gpu.clone().in_file("a.glb"), gpu);
        assert!(Error::from(GpuError::Cancelled).is_cancelled());
    }
}
