//! One topic into one channel: a deep, non-blocking subscription to this run's writer of the
//! topic ([`Ipc::recording_receiver_from`]: the publishers never wait for it; when it falls a
//! quarter second behind it loses the oldest samples), each sample logged as JSON under its own
//! stamp, and what was lost or refused counted.

use std::sync::Arc;

use anyhow::{Context, Result};
use foxglove::{ChannelBuilder, PartialMetadata, RawChannel, Schema};
use ipc_types::services::{Ipc, RECORDING_BUFFER, Receiver};
use recording::channels::{JSON, JSON_SCHEMA, Recorded, schema_name, topic};
use recording::schema::json_schema;
use serde::Serialize;

/// What one channel recorded.
#[derive(Debug, Default, Clone, Serialize)]
pub struct TapCounts {
    /// Messages written.
    pub recorded: u64,
    /// Messages missing from the publisher's numbering (for the types that number every message,
    /// [`Recorded::seq`]): lost by the recorder, or never sent (a scheduled `feedback-stop`
    /// fault's silence).
    pub seq_gaps: u64,
    /// Drains that found the subscription's buffer full: samples may have been lost there
    /// (the only sign for the poses, which carry no such number).
    pub buffer_full: u64,
    /// Times the numbering went back (a publisher restarted, or the daemon's seq-0 STOP on its
    /// way out): not a loss.
    pub restarts: u64,
    /// The first number seen: above the publisher's first, the recorder started late.
    pub first_seq: Option<u64>,
    /// Samples of a publisher other than this run's writer of the topic (a stray or rogue
    /// process): refused, not recorded; its processes refuse them too.
    pub unpaired: u64,
}

pub struct Tap<T: Recorded> {
    receiver: Receiver<T>,
    channel: Arc<RawChannel>,
    last_seq: Option<u64>,
    json: Vec<u8>,
    pub counts: TapCounts,
}

impl<T: Recorded> Tap<T> {
    /// Records what node `writer` of this run publishes on `T`'s topic.
    pub fn new(ipc: &Ipc, writer: &str) -> Result<Self> {
        let receiver = ipc.recording_receiver_from::<T>(writer)?;
        let channel = ChannelBuilder::new(topic::<T>())
            .message_encoding(JSON)
            .schema(Schema::new(schema_name::<T>(), JSON_SCHEMA, json_schema::<T>()))
            .build_raw()
            .with_context(|| format!("creating channel {}", topic::<T>()))?;
        Ok(Self {
            receiver,
            channel,
            last_seq: None,
            json: Vec::with_capacity(1024),
            counts: TapCounts::default(),
        })
    }

    /// Logs every waiting sample; `each` sees it too (the 3D views). `to_unix_ns` maps the
    /// message's monotonic stamp to its log time. Returns how many there were.
    pub fn drain(&mut self, to_unix_ns: impl Fn(u64) -> u64, mut each: impl FnMut(&T)) -> Result<usize> {
        let mut n = 0;
        while let Some(msg) = self.receiver.receive()? {
            n += 1;
            self.count_seq(msg.seq());
            self.json.clear();
            serde_json::to_writer(&mut self.json, &msg).context("serializing a message")?;
            self.channel
                .log_with_meta(&self.json, PartialMetadata::with_log_time(to_unix_ns(msg.stamp_ns())));
            self.counts.recorded += 1;
            each(&msg);
        }
        if n >= RECORDING_BUFFER {
            self.counts.buffer_full += 1;
        }
        self.counts.unpaired = self.receiver.refused();
        Ok(n)
    }

    fn count_seq(&mut self, seq: Option<u64>) {
        let Some(seq) = seq else { return };
        match self.last_seq {
            Some(last) if seq > last => self.counts.seq_gaps += seq - last - 1,
            Some(_) => self.counts.restarts += 1,
            None => self.counts.first_seq = Some(seq),
        }
        self.last_seq = Some(seq);
    }
}
