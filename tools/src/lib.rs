//! democap's host tools. Everything the box itself runs lives below this crate (core, sim);
//! these are the programs a developer or a training pipeline runs on a PC.

pub mod baselines;
pub mod dataset;
pub mod eval;
pub mod export;
pub mod frames;
pub mod golden;
pub mod npy;
pub mod placement_fit;
pub mod protocol_vectors;
pub mod recv;
pub mod refine;
pub mod snapshot;
