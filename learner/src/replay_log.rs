//! The online replay on disk: an append-only log of every transition the learner stored, in
//! the order it stored them, synced before any of them is acknowledged. A learner that resumes
//! reads it back into the same replay (the demonstrations are cut again from their file).
//!
//! File: an 8-byte magic, the run's descriptor (a length-prefixed string: a log of another
//! run's sizes is refused), then frames `[len u32][crc32 u32][payload]`, little-endian. A frame
//! cut short by a crash (or failing its checksum) ends the log: it and whatever follows are
//! cut off on open, with a warning that says how many bytes went.

use std::fs::{File, OpenOptions};
use std::io::{BufWriter, Read, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail, ensure};
use rtexpo_rollout::ChunkTransition;
use tracing::warn;

const MAGIC: &[u8; 8] = b"RTXLOG01";

/// One stored transition and its sequence number in its actor incarnation's stream.
#[derive(Debug, Clone, PartialEq)]
pub struct Entry {
    pub seq: u64,
    pub t: ChunkTransition,
}

/// The open log, positioned at its end.
pub struct ReplayLog {
    file: BufWriter<File>,
    path: PathBuf,
    unsynced: usize,
    frames: u64,
    buf: Vec<u8>,
}

impl ReplayLog {
    /// Creates an empty log at `path` (replacing any) for a run described by `descriptor`.
    pub fn create(path: &Path, descriptor: &str) -> Result<Self> {
        let mut file =
            File::create(path).with_context(|| format!("creating {}", path.display()))?;
        let mut head = MAGIC.to_vec();
        put_bytes(&mut head, descriptor.as_bytes());
        file.write_all(&head)?;
        file.sync_all()?;
        sync_dir(path)?;
        Ok(Self {
            file: BufWriter::new(file),
            path: path.to_path_buf(),
            unsynced: 0,
            frames: 0,
            buf: Vec::new(),
        })
    }

    /// Opens the log at `path` to go on with it: every entry in order, and the log positioned
    /// after the last whole one (a torn tail is cut off).
    pub fn resume(path: &Path, descriptor: &str) -> Result<(Self, Vec<Entry>)> {
        let mut file = OpenOptions::new()
            .read(true)
            .write(true)
            .open(path)
            .with_context(|| format!("opening the replay log {}", path.display()))?;
        let mut bytes = Vec::new();
        file.read_to_end(&mut bytes)?;
        let (mut r, found) = Reader::header(&bytes, path)?;
        ensure!(
            found == descriptor.as_bytes(),
            "{}: the replay log is of another run ({}), this one is {descriptor}",
            path.display(),
            String::from_utf8_lossy(found)
        );
        let mut entries = Vec::new();
        let mut good = r.at;
        while r.at < bytes.len() {
            let reason = match r.frame() {
                Some(Ok(e)) => {
                    entries.push(e);
                    good = r.at;
                    continue;
                }
                Some(Err(reason)) => reason,
                None => "cut short",
            };
            warn!(
                log = %path.display(),
                frames = entries.len(),
                dropped_bytes = bytes.len() - good,
                reason,
                "replay log: cutting off a damaged tail (a crash mid-write)"
            );
            break;
        }
        if good < bytes.len() {
            file.set_len(good as u64)?;
            file.sync_all()?;
        }
        file.seek(SeekFrom::Start(good as u64))?;
        let frames = entries.len() as u64;
        Ok((
            Self {
                file: BufWriter::new(file),
                path: path.to_path_buf(),
                unsynced: 0,
                frames,
                buf: Vec::new(),
            },
            entries,
        ))
    }

    /// Reads a log without opening it for writing (inspection): its descriptor and entries
    /// up to the first damaged frame.
    pub fn read(path: &Path) -> Result<(String, Vec<Entry>)> {
        let bytes = std::fs::read(path)
            .with_context(|| format!("reading the replay log {}", path.display()))?;
        let (mut r, descriptor) = Reader::header(&bytes, path)?;
        let descriptor = String::from_utf8_lossy(descriptor).into_owned();
        let mut entries = Vec::new();
        while let Some(Ok(e)) = r.frame() {
            entries.push(e);
        }
        Ok((descriptor, entries))
    }

    /// Appends transition `t`, sequence number `seq` of its actor incarnation (buffered:
    /// durable at the next [`Self::sync`]).
    pub fn append(&mut self, seq: u64, t: &ChunkTransition) -> Result<()> {
        self.buf.clear();
        encode(seq, t, &mut self.buf);
        let mut head = [0u8; 8];
        head[..4].copy_from_slice(&(self.buf.len() as u32).to_le_bytes());
        head[4..].copy_from_slice(&crc32fast::hash(&self.buf).to_le_bytes());
        self.file.write_all(&head)?;
        self.file.write_all(&self.buf)?;
        self.unsynced += 1;
        self.frames += 1;
        Ok(())
    }

    /// Writes out and syncs what was appended; true if there was anything.
    pub fn sync(&mut self) -> Result<bool> {
        if self.unsynced == 0 {
            return Ok(false);
        }
        self.file
            .flush()
            .and_then(|_| self.file.get_ref().sync_data())
            .with_context(|| format!("syncing {}", self.path.display()))?;
        self.unsynced = 0;
        Ok(true)
    }

    /// Entries in the log.
    pub fn frames(&self) -> u64 {
        self.frames
    }
}

/// Syncs the folder holding `path` (a created or renamed file's name is durable).
pub fn sync_dir(path: &Path) -> Result<()> {
    let dir = path.parent().filter(|p| !p.as_os_str().is_empty());
    File::open(dir.unwrap_or(Path::new(".")))?.sync_all()?;
    Ok(())
}

const TERMINATED: u32 = 1;
const TRUNCATED: u32 = 2;
const SUCCESS: u32 = 4;
const CRITIC_ONLY: u32 = 8;

fn put_bytes(out: &mut Vec<u8>, b: &[u8]) {
    out.extend_from_slice(&(b.len() as u32).to_le_bytes());
    out.extend_from_slice(b);
}

fn put_floats(out: &mut Vec<u8>, v: &[f32]) {
    out.extend_from_slice(&(v.len() as u32).to_le_bytes());
    for x in v {
        out.extend_from_slice(&x.to_le_bytes());
    }
}

fn encode(seq: u64, t: &ChunkTransition, out: &mut Vec<u8>) {
    let bit = |on: bool, b: u32| if on { b } else { 0 };
    let flags = bit(t.terminated, TERMINATED)
        | bit(t.truncated, TRUNCATED)
        | bit(t.success, SUCCESS)
        | bit(t.critic_only, CRITIC_ONLY);
    out.extend_from_slice(&seq.to_le_bytes());
    out.extend_from_slice(&t.actor.to_le_bytes());
    out.extend_from_slice(&t.incarnation.to_le_bytes());
    out.extend_from_slice(&t.episode.to_le_bytes());
    out.extend_from_slice(&t.policy_version.to_le_bytes());
    out.extend_from_slice(&flags.to_le_bytes());
    out.extend_from_slice(&t.reward.to_le_bytes());
    for v in [
        &t.policy_obs,
        &t.prefix,
        &t.critic_obs,
        &t.action,
        &t.base_action,
        &t.next_critic_obs,
        &t.next_policy_obs,
        &t.next_prefix,
        &t.latent,
    ] {
        put_floats(out, v);
    }
}

struct Reader<'a> {
    bytes: &'a [u8],
    at: usize,
}

impl<'a> Reader<'a> {
    /// A reader past the header of the log `bytes` (read from `path`), and its descriptor.
    fn header(bytes: &'a [u8], path: &Path) -> Result<(Self, &'a [u8])> {
        let mut r = Reader { bytes, at: 0 };
        ensure!(
            r.take(8) == Some(MAGIC.as_slice()),
            "{}: not an rtexpo replay log",
            path.display()
        );
        let Some(descriptor) = r.bytes_field() else {
            bail!("{}: the replay log's header is cut short", path.display());
        };
        Ok((r, descriptor))
    }

    fn take(&mut self, n: usize) -> Option<&'a [u8]> {
        let s = self.bytes.get(self.at..self.at.checked_add(n)?)?;
        self.at += n;
        Some(s)
    }
    fn u32(&mut self) -> Option<u32> {
        Some(u32::from_le_bytes(self.take(4)?.try_into().ok()?))
    }
    fn u64(&mut self) -> Option<u64> {
        Some(u64::from_le_bytes(self.take(8)?.try_into().ok()?))
    }
    fn bytes_field(&mut self) -> Option<&'a [u8]> {
        let n = self.u32()? as usize;
        self.take(n)
    }
    fn floats(&mut self) -> Option<Vec<f32>> {
        let n = self.u32()? as usize;
        let b = self.take(n.checked_mul(4)?)?;
        Some(
            b.chunks_exact(4)
                .map(|c| f32::from_le_bytes(c.try_into().unwrap()))
                .collect(),
        )
    }

    /// The next frame: `None` if cut short, `Some(Err)` if its checksum or contents are bad.
    fn frame(&mut self) -> Option<Result<Entry, &'static str>> {
        let len = self.u32()? as usize;
        let crc = self.u32()?;
        let payload = self.take(len)?;
        if crc32fast::hash(payload) != crc {
            return Some(Err("checksum mismatch"));
        }
        Some(decode(payload).ok_or("malformed frame"))
    }
}

fn decode(payload: &[u8]) -> Option<Entry> {
    let mut r = Reader {
        bytes: payload,
        at: 0,
    };
    let seq = r.u64()?;
    let actor = r.u32()?;
    let incarnation = r.u32()?;
    let episode = r.u64()?;
    let policy_version = r.u64()?;
    let flags = r.u32()?;
    let reward = f32::from_le_bytes(r.take(4)?.try_into().ok()?);
    let mut v = || r.floats();
    let t = ChunkTransition {
        policy_obs: v()?,
        prefix: v()?,
        critic_obs: v()?,
        action: v()?,
        base_action: v()?,
        next_critic_obs: v()?,
        next_policy_obs: v()?,
        next_prefix: v()?,
        latent: v()?,
        reward,
        terminated: flags & TERMINATED != 0,
        truncated: flags & TRUNCATED != 0,
        success: flags & SUCCESS != 0,
        critic_only: flags & CRITIC_ONLY != 0,
        episode,
        actor,
        incarnation,
        policy_version,
    };
    (r.at == payload.len()).then_some(Entry { seq, t })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn entry(seq: u64) -> Entry {
        Entry {
            seq,
            t: ChunkTransition {
                policy_obs: vec![seq as f32, 0.5],
                prefix: vec![-1.0],
                critic_obs: vec![1.0, 2.0, 3.0],
                action: vec![0.25; 4],
                base_action: vec![0.5; 4],
                reward: 0.75,
                truncated: seq.is_multiple_of(2),
                episode: 3,
                actor: 1,
                incarnation: 9,
                policy_version: 4,
                ..Default::default()
            },
        }
    }

    #[test]
    fn a_log_reads_back_as_written_and_a_torn_tail_is_cut_off() {
        let dir = std::env::temp_dir().join(format!("rtxlog{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("replay.log");
        let mut log = ReplayLog::create(&path, "dims A").unwrap();
        for s in 1..=3 {
            let e = entry(s);
            log.append(e.seq, &e.t).unwrap();
        }
        assert!(log.sync().unwrap());
        assert!(!log.sync().unwrap(), "nothing new to sync");
        drop(log);
        let whole = std::fs::metadata(&path).unwrap().len();
        // A crash mid-write: half a frame at the end.
        let mut f = OpenOptions::new().append(true).open(&path).unwrap();
        f.write_all(&[7, 0, 0, 0, 1, 2]).unwrap();
        drop(f);
        let (mut log, back) = ReplayLog::resume(&path, "dims A").unwrap();
        assert_eq!(back, (1..=3).map(entry).collect::<Vec<_>>());
        assert_eq!(std::fs::metadata(&path).unwrap().len(), whole, "tail cut");
        log.append(4, &entry(4).t).unwrap();
        log.sync().unwrap();
        drop(log);
        let (_, back) = ReplayLog::resume(&path, "dims A").unwrap();
        assert_eq!(back.len(), 4);
        let err = ReplayLog::resume(&path, "dims B")
            .err()
            .unwrap()
            .to_string();
        assert!(err.contains("another run"), "{err}");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
