//! The thin wasm-bindgen layer: the page's entry points. Every export returns a Result that
//! becomes a JS Error; nothing panics across the boundary.
