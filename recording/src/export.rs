//! A recording as one CSV file per JSON channel, for spreadsheets and pandas: a `log_time_ns`
//! column, then every field of the message in its declared order, nested objects and arrays flattened to
//! `pose.x` and `rejected_by_reason.3`; `null` (NaN) is an empty cell.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use serde_json::Value;

use crate::channels::JSON;
use crate::read::Recording;

/// Writes `<out_dir>/<topic with / as _>.csv` for each JSON channel; returns the files.
pub fn to_csv(recording: &Recording, out_dir: &Path) -> Result<Vec<PathBuf>> {
    std::fs::create_dir_all(out_dir).with_context(|| format!("creating {}", out_dir.display()))?;
    let mut files = Vec::new();
    for (topic, channel) in &recording.channels {
        if channel.message_encoding != JSON {
            continue;
        }
        let file = out_dir.join(format!("{}.csv", topic.trim_start_matches('/').replace('/', "_")));
        let mut out =
            csv::Writer::from_path(&file).with_context(|| format!("creating {}", file.display()))?;
        let mut header: Option<Vec<String>> = None;
        for (log_time, message) in recording.json(topic)? {
            let mut cells = Vec::new();
            flatten("", &message, &mut cells);
            if header.is_none() {
                let names =
                    std::iter::once("log_time_ns".to_string()).chain(cells.iter().map(|(k, _)| k.clone()));
                let names: Vec<String> = names.collect();
                out.write_record(&names)?;
                header = Some(names);
            }
            out.write_record(std::iter::once(log_time.to_string()).chain(cells.into_iter().map(|(_, v)| v)))?;
        }
        out.flush()?;
        files.push(file);
    }
    Ok(files)
}

/// Leaf fields of `value` in order, named by their path.
fn flatten(prefix: &str, value: &Value, cells: &mut Vec<(String, String)>) {
    let name = |key: &str| if prefix.is_empty() { key.to_string() } else { format!("{prefix}.{key}") };
    match value {
        Value::Object(map) => map.iter().for_each(|(k, v)| flatten(&name(k), v, cells)),
        Value::Array(items) => {
            items.iter().enumerate().for_each(|(i, v)| flatten(&name(&i.to_string()), v, cells))
        }
        Value::Null => cells.push((prefix.to_string(), String::new())),
        Value::String(s) => cells.push((prefix.to_string(), s.clone())),
        other => cells.push((prefix.to_string(), other.to_string())),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nested_fields_flatten_in_order_and_null_is_empty() {
        let v = serde_json::json!({"pose": {"x": 1.5, "y": null}, "counts": [3, 4], "seq": 7});
        let mut cells = Vec::new();
        flatten("", &v, &mut cells);
        let expected =
            [("pose.x", "1.5"), ("pose.y", ""), ("counts.0", "3"), ("counts.1", "4"), ("seq", "7")];
        let got: Vec<(&str, &str)> = cells.iter().map(|(k, v)| (k.as_str(), v.as_str())).collect();
        assert_eq!(got, expected);
    }
}
