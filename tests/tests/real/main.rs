//! The real processes, one test at a time (`tests::system::serial`). One test binary for all of
//! them: each links the whole workspace, and six of them cost CI six links.

mod odrive;
mod recording;
mod refusals;
mod signals;
mod system;
mod vrpn;
