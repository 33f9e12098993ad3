//! CPU references of every GPU op, same names and argument order as the GPU versions.
pub mod sample;
pub mod style;
