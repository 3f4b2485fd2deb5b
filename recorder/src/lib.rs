//! The recorder: a process off the real-time path that subscribes to every topic and writes
//! each message to `run.mcap` as it travelled ([`tap`]), adds the Foxglove messages that make the
//! 3D panel show the run ([`scene`]), and can serve all of it live ([`run`]).

pub mod run;
pub mod scene;
pub mod tap;
