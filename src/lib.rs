//! smgraph's native core: the data pipeline (shuffles, windows, node
//! permutations, batch gathers) and the int8 rollout of the NRI's GRU decoder.
//! Pure Rust, with an optional pyo3 binding (`--features python`, turned on by
//! maturin) exposed as `smgraph._native`.

pub mod error;
pub mod gather;
pub mod gru_rollout;
pub mod permute;
pub mod qgemm;
pub mod shuffle;
pub mod windows;

#[cfg(feature = "python")]
mod python;
