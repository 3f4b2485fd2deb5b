//! The real processes, one test at a time (`tests::system::serial`). One test binary for all of
//! them: each test binary links the whole workspace again.

mod odrive;
mod recording;
mod refusals;
mod signals;
mod supervisor;
mod system;
mod vrpn;
