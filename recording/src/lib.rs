//! A run's recording (`run.mcap`): which channels it holds and how each message is written
//! ([`channels`]), its JSON Schemas ([`schema`]), reading it back ([`read`]) and its export to
//! one CSV per channel ([`export`]). The recorder process writes it (a simulated run: [`write`]);
//! the plots, the export, the replay of the daemon and the tests read it.

pub mod channels;
pub mod export;
pub mod read;
pub mod schema;
pub mod write;
