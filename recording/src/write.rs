//! Writing a recording without the recorder process: the same channels ([`crate::channels`]),
//! schemas and metadata, for a run that never went over iceoryx2 (the simulation's). Messages
//! are logged under their own stamps, mapped by the offset in the `clock` metadata.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::Path;

use anyhow::{Context, Result};
use mcap::records::{MessageHeader, Metadata};
use mcap::{Compression, WriteOptions};

use crate::channels::{CLOCK_METADATA, JSON, JSON_SCHEMA, Recorded, SCENARIO_METADATA, schema_name, topic};
use crate::schema::json_schema;

pub struct Writer {
    mcap: mcap::Writer<BufWriter<File>>,
    /// Channel id and next sequence number by topic.
    channels: BTreeMap<String, (u16, u32)>,
    unix_minus_monotonic_ns: i128,
    json: Vec<u8>,
}

impl Writer {
    /// A new recording at `path` of the scenario `toml` (read from `scenario_path`), whose stamps
    /// are `unix_minus_monotonic_ns` behind Unix time.
    pub fn create(
        path: &Path,
        toml: &str,
        scenario_path: &str,
        unix_minus_monotonic_ns: i128,
    ) -> Result<Self> {
        let file = File::create_new(path).with_context(|| format!("creating {}", path.display()))?;
        let options = WriteOptions::new().compression(Some(Compression::Lz4));
        let mut mcap =
            options.create(BufWriter::new(file)).with_context(|| format!("writing {}", path.display()))?;
        let meta = |name: &str, kv: BTreeMap<String, String>| Metadata { name: name.into(), metadata: kv };
        mcap.write_metadata(&meta(
            SCENARIO_METADATA,
            BTreeMap::from([("toml".into(), toml.into()), ("path".into(), scenario_path.into())]),
        ))?;
        mcap.write_metadata(&meta(
            CLOCK_METADATA,
            BTreeMap::from([("unix_minus_monotonic_ns".into(), unix_minus_monotonic_ns.to_string())]),
        ))?;
        Ok(Self { mcap, channels: BTreeMap::new(), unix_minus_monotonic_ns, json: Vec::with_capacity(1024) })
    }

    /// Logs `msg` on its channel under its own stamp.
    pub fn add<T: Recorded>(&mut self, msg: &T) -> Result<()> {
        let t = topic::<T>();
        let (id, seq) = match self.channels.get_mut(&t) {
            Some(c) => c,
            None => {
                let schema = self.mcap.add_schema(&schema_name::<T>(), JSON_SCHEMA, &json_schema::<T>())?;
                let id = self.mcap.add_channel(schema, &t, JSON, &BTreeMap::new())?;
                self.channels.entry(t).or_insert((id, 0))
            }
        };
        *seq += 1;
        self.json.clear();
        serde_json::to_writer(&mut self.json, msg)?;
        let at = (msg.stamp_ns() as i128 + self.unix_minus_monotonic_ns).clamp(0, u64::MAX as i128) as u64;
        let header = MessageHeader { channel_id: *id, sequence: *seq, log_time: at, publish_time: at };
        self.mcap.write_to_known_channel(&header, &self.json)?;
        Ok(())
    }

    pub fn finish(mut self) -> Result<()> {
        self.mcap.finish()?;
        Ok(())
    }
}
