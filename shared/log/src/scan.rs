//! Reading any log file message by message (also one whose writer died), and rebuilding a
//! finished file from such a one.

use std::collections::{BTreeMap, HashMap};
use std::fs;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use enumset::enum_set;
use mcap::read::Options;

use crate::part_path;

/// How far [`scan`] got through a file.
#[derive(Debug, Clone, PartialEq)]
pub struct ScanReport {
    pub messages: u64,
    /// The file ended with a summary and every record was read (chunk CRCs checked).
    pub complete: bool,
    /// Why reading stopped early (truncated or damaged data), if it did.
    pub stopped: Option<String>,
}

/// Calls `f` with every message of the MCAP file at `path`, in file order, checking chunk CRCs.
/// A file whose writer died (no summary, a truncated last chunk) is read up to the last record
/// that is whole: the report says so, it is not an error. Errors: the file cannot be read or
/// does not start like an MCAP file, or `f` fails.
pub fn scan(path: &Path, mut f: impl FnMut(&mcap::Message) -> Result<()>) -> Result<ScanReport> {
    let bytes = fs::read(path).with_context(|| format!("{}: cannot read", path.display()))?;
    let stream = mcap::MessageStream::new_with_options(
        &bytes,
        enum_set!(Options::IgnoreEndMagic | Options::ValidateChunkCrcs),
    )
    .map_err(|e| anyhow::anyhow!("{}: not an MCAP file: {e}", path.display()))?;
    let mut report = ScanReport {
        messages: 0,
        complete: false,
        stopped: None,
    };
    for message in stream {
        match message {
            Ok(m) => {
                f(&m)?;
                report.messages += 1;
            }
            Err(e) => {
                report.stopped = Some(e.to_string());
                break;
            }
        }
    }
    report.complete = report.stopped.is_none()
        && bytes.ends_with(mcap::MAGIC)
        && matches!(mcap::Summary::read(&bytes), Ok(Some(_)));
    Ok(report)
}

/// What [`recover`] wrote.
#[derive(Debug, Clone, PartialEq)]
pub struct Recovered {
    pub output: PathBuf,
    pub messages: u64,
    pub channels: usize,
    /// From [`scan`] of the input.
    pub input: ScanReport,
}

/// Writes a finished MCAP file `output` holding every message [`scan`] reads from `input`
/// (e.g. the `.part` file of a process that was killed: everything up to its last flush), with
/// the same topics, schemas, sequence numbers and times. `output` is written as `<output>.part`
/// and renamed when finished.
pub fn recover(input: &Path, output: &Path) -> Result<Recovered> {
    let part = part_path(output);
    let mut writer = crate::create_part_writer(&part)?;
    let mut schemas: HashMap<(String, String, Vec<u8>), u16> = HashMap::new();
    let mut channels: HashMap<u16, u16> = HashMap::new();
    let mut messages = 0;
    let report = scan(input, |m| {
        let channel = &m.channel;
        let id = match channels.get(&channel.id) {
            Some(&id) => id,
            None => {
                let schema_id = match &channel.schema {
                    Some(s) => {
                        let key = (s.name.clone(), s.encoding.clone(), s.data.to_vec());
                        match schemas.get(&key) {
                            Some(&id) => id,
                            None => {
                                let id = writer.add_schema(&s.name, &s.encoding, &s.data)?;
                                schemas.insert(key, id);
                                id
                            }
                        }
                    }
                    None => 0,
                };
                let metadata: BTreeMap<String, String> = channel.metadata.clone();
                let id = writer.add_channel(
                    schema_id,
                    &channel.topic,
                    &channel.message_encoding,
                    &metadata,
                )?;
                channels.insert(channel.id, id);
                id
            }
        };
        let header = mcap::records::MessageHeader {
            channel_id: id,
            sequence: m.sequence,
            log_time: m.log_time,
            publish_time: m.publish_time,
        };
        writer.write_to_known_channel(&header, &m.data)?;
        messages += 1;
        Ok(())
    })?;
    crate::finish_file(writer, &part, output)?;
    Ok(Recovered {
        output: output.to_path_buf(),
        messages,
        channels: channels.len(),
        input: report,
    })
}
