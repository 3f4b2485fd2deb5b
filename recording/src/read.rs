//! Reading a recording back: every message by channel, the metadata records, and whether the file
//! was cut short (a killed recorder leaves its file without an end; what it wrote before reads).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use mcap::read::{LinearReader, MessageStream, Options};
use mcap::records::Record;
use serde::de::{self, DeserializeOwned, Deserializer, IntoDeserializer, Visitor};
use serde_json::Value;

use crate::channels::{JSON, Recorded, SCENARIO_METADATA};

/// One channel of a recording.
#[derive(Debug, Default)]
pub struct Channel {
    pub schema_name: String,
    pub schema_encoding: String,
    pub message_encoding: String,
    /// Each message's log time [ns since 1970] and payload, in file order.
    pub messages: Vec<(u64, Vec<u8>)>,
}

#[derive(Debug)]
pub struct Recording {
    pub path: PathBuf,
    /// By topic.
    pub channels: BTreeMap<String, Channel>,
    /// The metadata records by name.
    pub metadata: BTreeMap<String, BTreeMap<String, String>>,
    /// Why reading stopped before the file's end, if it did (a recorder killed mid-write).
    pub truncated: Option<String>,
}

impl Recording {
    pub fn open(path: &Path) -> Result<Self> {
        let bytes = std::fs::read(path).with_context(|| format!("reading {}", path.display()))?;
        let mut recording = Recording {
            path: path.to_path_buf(),
            channels: BTreeMap::new(),
            metadata: BTreeMap::new(),
            truncated: None,
        };
        // A file cut short has no end magic; a chunk that does not match its CRC ends the read.
        let lenient = Options::IgnoreEndMagic | Options::ValidateChunkCrcs;
        for message in
            MessageStream::new_with_options(&bytes, lenient).with_context(|| format!("{}", path.display()))?
        {
            match message {
                Ok(m) => {
                    let channel =
                        recording.channels.entry(m.channel.topic.clone()).or_insert_with(|| Channel {
                            schema_name: m
                                .channel
                                .schema
                                .as_ref()
                                .map(|s| s.name.clone())
                                .unwrap_or_default(),
                            schema_encoding: m
                                .channel
                                .schema
                                .as_ref()
                                .map(|s| s.encoding.clone())
                                .unwrap_or_default(),
                            message_encoding: m.channel.message_encoding.clone(),
                            messages: Vec::new(),
                        });
                    channel.messages.push((m.log_time, m.data.into_owned()));
                }
                Err(e) => {
                    recording.truncated = Some(e.to_string());
                    break;
                }
            }
        }
        let mut footer = false;
        for record in
            LinearReader::new_with_options(&bytes, lenient).with_context(|| format!("{}", path.display()))?
        {
            match record {
                Ok(Record::Metadata(m)) => {
                    recording.metadata.insert(m.name, m.metadata);
                }
                Ok(Record::Footer(_)) => footer = true,
                Ok(_) => {}
                Err(_) => break,
            }
        }
        // Cut between two records (the kill came after a whole chunk was written): every record
        // reads, but the file has no footer, so its writer did not finish it.
        if !footer && recording.truncated.is_none() {
            recording.truncated = Some("no footer: the file ends before its writer finished it".into());
        }
        Ok(recording)
    }

    /// The JSON messages of `topic`, parsed, with their log times; empty if the recording has
    /// no such channel.
    pub fn json(&self, topic: &str) -> Result<Vec<(u64, Value)>> {
        let Some(channel) = self.channels.get(topic) else { return Ok(Vec::new()) };
        if channel.message_encoding != JSON {
            bail!("{}: channel {topic} is {}, not JSON", self.path.display(), channel.message_encoding);
        }
        channel
            .messages
            .iter()
            .enumerate()
            .map(|(i, (t, data))| {
                serde_json::from_slice(data)
                    .map(|v| (*t, v))
                    .with_context(|| format!("{}: {topic}, message {i}", self.path.display()))
            })
            .collect()
    }

    /// The messages of `T`'s channel, decoded ([`decode`]), with their log times.
    pub fn messages<T: Recorded + DeserializeOwned>(&self) -> Result<Vec<(u64, T)>> {
        let topic = crate::channels::topic::<T>();
        self.json(&topic)?
            .iter()
            .enumerate()
            .map(|(i, (t, v))| {
                decode(v)
                    .map(|m| (*t, m))
                    .with_context(|| format!("{}: {topic}, message {i}", self.path.display()))
            })
            .collect()
    }

    /// The scenario the run used, as its file's text.
    pub fn scenario_toml(&self) -> Result<&str> {
        self.metadata
            .get(SCENARIO_METADATA)
            .and_then(|m| m.get("toml"))
            .map(String::as_str)
            .with_context(|| format!("{}: no `{SCENARIO_METADATA}` metadata record", self.path.display()))
    }
}

/// A recorded message as its type: the JSON as written, where `null` stands for a number that was
/// not finite (JSON has no NaN or infinity; both read back as NaN).
pub fn decode<T: DeserializeOwned>(v: &Value) -> Result<T> {
    Ok(T::deserialize(NanTolerant(v))?)
}

/// A JSON value as serde reads it, but a `null` reads as NaN where a number is wanted.
struct NanTolerant<'a>(&'a Value);

impl<'de, 'a> Deserializer<'de> for NanTolerant<'a> {
    type Error = serde_json::Error;

    fn deserialize_any<V: Visitor<'de>>(self, visitor: V) -> Result<V::Value, Self::Error> {
        match self.0 {
            Value::Null => visitor.visit_f64(f64::NAN),
            Value::Bool(b) => visitor.visit_bool(*b),
            Value::Number(n) => match (n.as_u64(), n.as_i64(), n.as_f64()) {
                (Some(u), _, _) => visitor.visit_u64(u),
                (_, Some(i), _) => visitor.visit_i64(i),
                (_, _, Some(f)) => visitor.visit_f64(f),
                _ => Err(de::Error::custom("a number that is none")),
            },
            Value::String(s) => visitor.visit_str(s),
            Value::Array(a) => visitor.visit_seq(de::value::SeqDeserializer::new(a.iter().map(NanTolerant))),
            Value::Object(o) => visitor.visit_map(de::value::MapDeserializer::new(
                o.iter().map(|(k, v)| (k.as_str(), NanTolerant(v))),
            )),
        }
    }

    serde::forward_to_deserialize_any! {
        bool i8 i16 i32 i64 i128 u8 u16 u32 u64 u128 f32 f64 char str string bytes byte_buf option unit
        unit_struct newtype_struct seq tuple tuple_struct map struct enum identifier ignored_any
    }
}

impl<'de, 'a> IntoDeserializer<'de, serde_json::Error> for NanTolerant<'a> {
    type Deserializer = Self;
    fn into_deserializer(self) -> Self {
        self
    }
}

/// A number field of a JSON message; `null` (how JSON writes NaN) and absent fields are NaN.
pub fn number(message: &Value, field: &str) -> f64 {
    message.get(field).and_then(Value::as_f64).unwrap_or(f64::NAN)
}

/// An integer field (stamps, counters, codes); 0 if absent.
pub fn integer(message: &Value, field: &str) -> u64 {
    message.get(field).and_then(Value::as_u64).unwrap_or(0)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A writer killed right after a whole chunk reached the file leaves every record readable
    /// and no footer: read, and reported as cut. The same file finished is not.
    #[test]
    fn a_file_cut_between_two_records_is_cut_and_a_finished_one_is_not() {
        let dir = std::env::temp_dir().join(format!("recording-cut-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let (path, cut) = (dir.join("run.mcap"), dir.join("cut.mcap"));
        let file = std::io::BufWriter::new(std::fs::File::create(&path).unwrap());
        let mut w = mcap::Writer::new(file).unwrap();
        let channel = w.add_channel(0, "/t", JSON, &BTreeMap::new()).unwrap();
        let header =
            mcap::records::MessageHeader { channel_id: channel, sequence: 1, log_time: 1, publish_time: 1 };
        w.write_to_known_channel(&header, b"{}").unwrap();
        w.flush().unwrap();
        std::fs::copy(&path, &cut).unwrap();
        w.finish().unwrap();
        drop(w);

        assert_eq!(Recording::open(&path).unwrap().truncated, None);
        let r = Recording::open(&cut).unwrap();
        assert!(r.truncated.is_some(), "{r:?}");
        assert_eq!(r.channels["/t"].messages.len(), 1);
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
