//! smgraph's data-pipeline core: pure Rust, with an optional pyo3 binding
//! (`--features python`, turned on by maturin) exposed as `smgraph._native`.

pub mod error;
pub mod gather;
pub mod permute;
pub mod shuffle;
pub mod windows;

#[cfg(feature = "python")]
mod python;
