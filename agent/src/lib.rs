//! l2d-agent: the learner and the task workflow. It owns the networks (actor, critic, their
//! targets, the VAE), DDPG with prioritised replay and Ornstein-Uhlenbeck exploration, the
//! task state machine of the paper's Figure 2 with exact undo, checkpoints, and the agent
//! thread that runs it all, taking [`messages::Command`]s and sending [`messages::Event`]s.
//!
//! This crate knows nothing of terminals: the console and the headless runner drive it
//! through messages only.

pub mod batch;
pub mod bench;
pub mod checkpoint;
pub mod conv;
pub mod decoder;
pub mod kernels;
pub mod learner;
pub mod messages;
pub mod nets;
pub mod noise;
pub mod optim;
pub mod pause;
pub mod policy;
pub mod replay;
pub mod runfolder;
pub mod slots;
pub mod summary;
pub mod sumtree;
pub mod vae;
pub mod workflow;

pub use learner::{
    ExplorationPolicy, Learner, LearnerConfig, LearnerSnapshot, Obs, ObsSpec, OptimiseReport,
    OptimiseStep, SnapshotCost,
};
