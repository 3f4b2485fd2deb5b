//! The `[recorder]` section: the recording of every run (`run.mcap`) and the live view.

use serde::Deserialize;

use crate::error::{Check, duration, positive, require};

/// The recorder process: it subscribes to every topic, never on the real-time path, writes
/// `RUN_DIR/run.mcap` and can serve the same channels to Foxglove over a WebSocket.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Recorder {
    /// The supervisor starts the recorder (and renders the plots from its file at the end).
    pub enabled: bool,
    /// Serve the channels live on a Foxglove WebSocket on `live_host:live_port` (the
    /// supervisor's `--live` sets it too).
    pub live: bool,
    /// The address the live view listens on: the loopback interface unless the lab wants it
    /// reachable (the WebSocket has no authentication).
    pub live_host: String,
    /// The live view's TCP port; one live view per host and port (namespaces do not separate
    /// them).
    pub live_port: u16,
    /// The open chunk is written to the file this often [ms]: a killed recorder loses about
    /// this much of the run (more if it was held up just before).
    pub flush_interval_ms: f64,
    /// The 3D views derived from the true state (its pose and frame) at this rate [Hz], at most
    /// `plant.rate_hz`; the true state itself is recorded at the plant's full rate.
    pub scene_rate_hz: f64,
    /// The path shown in the 3D view: the last this many seconds of the true pose.
    pub path_window_s: f64,
}

impl Default for Recorder {
    fn default() -> Self {
        Self {
            enabled: true,
            live: false,
            live_host: "127.0.0.1".into(),
            live_port: 8765,
            flush_interval_ms: 1000.0,
            scene_rate_hz: 50.0,
            path_window_s: 60.0,
        }
    }
}

impl Recorder {
    pub(crate) fn validate(&self, s: &str) -> Check {
        require(!self.live_host.is_empty(), s, "live_host", || "must name an address to listen on".into())?;
        require(self.live_port > 0, s, "live_port", || "must be a port number in 1..65535".into())?;
        duration(s, "flush_interval_ms", self.flush_interval_ms, 1e6)?;
        positive(s, "scene_rate_hz", self.scene_rate_hz)?;
        positive(s, "path_window_s", self.path_window_s)?;
        require(self.path_window_s <= 3600.0, s, "path_window_s", || {
            format!("must be at most an hour, got {}", self.path_window_s)
        })
    }
}
