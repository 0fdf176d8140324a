//! A training state as bytes: named sections (float buffers, counters, burn module and
//! optimizer records, RNG states) behind a magic number and a checksum. The learner's
//! checkpoint ([F7]: every network, target, optimizer moment, the temperature, the RNG and the
//! counters) is one of these; a reader names every section it needs and gets one clear line
//! for a missing or wrongly sized one.

use std::collections::HashMap;
use std::io::Write;
use std::path::Path;

use anyhow::{Context, Result, anyhow, bail, ensure};
use burn::module::Module;
use burn::optim::ModuleOptimizer;
use burn::store::ModuleRecord;
use burn::tensor::Bytes;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

const MAGIC: &[u8; 8] = b"RTXSTATE";

/// Builds the bytes of a state.
pub struct StateWriter {
    kind: String,
    sections: Vec<(String, Vec<u8>)>,
}

impl StateWriter {
    /// A state of `kind` (checked by the reader, e.g. "rt-expo-ft learner").
    pub fn new(kind: &str) -> Self {
        Self {
            kind: kind.to_string(),
            sections: Vec::new(),
        }
    }

    /// A section of raw bytes.
    pub fn bytes(&mut self, name: &str, b: Vec<u8>) {
        debug_assert!(
            self.sections.iter().all(|(n, _)| n != name),
            "section {name} twice"
        );
        self.sections.push((name.to_string(), b));
    }

    /// A section of floats.
    pub fn floats(&mut self, name: &str, v: &[f32]) {
        self.bytes(name, v.iter().flat_map(|x| x.to_le_bytes()).collect());
    }

    /// A section of counters.
    pub fn u64s(&mut self, name: &str, v: &[u64]) {
        self.bytes(name, v.iter().flat_map(|x| x.to_le_bytes()).collect());
    }

    /// A burn module's weights (and parameter ids).
    pub fn module<M: Module>(&mut self, name: &str, m: &M) -> Result<()> {
        let b = m
            .clone()
            .into_record()
            .into_bytes()
            .map_err(|e| anyhow!("serializing {name}: {e:?}"))?;
        self.bytes(name, b.to_vec());
        Ok(())
    }

    /// A burn optimizer's state (its moments, by parameter id).
    pub fn optimizer(&mut self, name: &str, o: &ModuleOptimizer) -> Result<()> {
        let b = o
            .into_bytes()
            .map_err(|e| anyhow!("serializing {name}: {e:?}"))?;
        self.bytes(name, b.to_vec());
        Ok(())
    }

    /// A ChaCha RNG's exact position (seed, stream, word position).
    pub fn rng(&mut self, name: &str, r: &ChaCha8Rng) {
        let mut b = r.get_seed().to_vec();
        b.extend_from_slice(&r.get_stream().to_le_bytes());
        b.extend_from_slice(&r.get_word_pos().to_le_bytes());
        self.bytes(name, b);
    }

    /// The state's bytes: magic, kind, sections, CRC-32 of everything before it.
    pub fn finish(self) -> Vec<u8> {
        let mut out = MAGIC.to_vec();
        let put = |out: &mut Vec<u8>, b: &[u8]| {
            out.extend_from_slice(&(b.len() as u64).to_le_bytes());
            out.extend_from_slice(b);
        };
        put(&mut out, self.kind.as_bytes());
        out.extend_from_slice(&(self.sections.len() as u32).to_le_bytes());
        for (name, b) in &self.sections {
            put(&mut out, name.as_bytes());
            put(&mut out, b);
        }
        let crc = crc32fast::hash(&out);
        out.extend_from_slice(&crc.to_le_bytes());
        out
    }
}

/// Reads the sections of a state.
pub struct StateReader {
    sections: HashMap<String, Vec<u8>>,
}

impl StateReader {
    /// Parses `bytes` as a state of `kind`.
    pub fn parse(bytes: &[u8], kind: &str) -> Result<Self> {
        ensure!(
            bytes.len() >= 12 && bytes.starts_with(MAGIC),
            "not an rtexpo training state"
        );
        let (body, crc) = bytes.split_at(bytes.len() - 4);
        ensure!(
            crc32fast::hash(body) == u32::from_le_bytes(crc.try_into()?),
            "checksum mismatch (the file is corrupt)"
        );
        let mut at = MAGIC.len();
        let mut take = |n: usize| field_at(body, &mut at, n);
        let len = |b: &[u8]| u64::from_le_bytes(b.try_into().unwrap()) as usize;
        let n = len(take(8)?);
        let found = take(n)?;
        ensure!(
            found == kind.as_bytes(),
            "a state of {:?}, not of {kind:?}",
            String::from_utf8_lossy(found)
        );
        let count = u32::from_le_bytes(take(4)?.try_into()?);
        let mut sections = HashMap::new();
        for _ in 0..count {
            let n = len(take(8)?);
            let name = String::from_utf8(take(n)?.to_vec())?;
            let n = len(take(8)?);
            sections.insert(name, take(n)?.to_vec());
        }
        ensure!(at == body.len(), "{} stray bytes", body.len() - at);
        Ok(Self { sections })
    }

    /// The names of the sections whose bytes differ between `self` and `other` (or that only
    /// one of them has), sorted.
    pub fn differing(&self, other: &StateReader) -> Vec<String> {
        let mut names: Vec<String> = self
            .sections
            .keys()
            .chain(other.sections.keys())
            .filter(|n| self.sections.get(*n) != other.sections.get(*n))
            .cloned()
            .collect();
        names.sort();
        names.dedup();
        names
    }

    /// The raw bytes of section `name`.
    pub fn bytes(&self, name: &str) -> Result<&[u8]> {
        self.sections
            .get(name)
            .map(|v| v.as_slice())
            .ok_or_else(|| anyhow!("section {name} is missing"))
    }

    /// Section `name` as floats, exactly `into.len()` of them.
    pub fn floats_into(&self, name: &str, into: &mut [f32]) -> Result<()> {
        let b = self.bytes(name)?;
        ensure!(
            b.len() == 4 * into.len(),
            "section {name} holds {} floats, the network has {}",
            b.len() / 4,
            into.len()
        );
        for (x, c) in into.iter_mut().zip(b.chunks_exact(4)) {
            *x = f32::from_le_bytes(c.try_into().unwrap());
        }
        Ok(())
    }

    /// Section `name` as exactly `N` counters.
    pub fn u64s<const N: usize>(&self, name: &str) -> Result<[u64; N]> {
        let b = self.bytes(name)?;
        ensure!(
            b.len() == 8 * N,
            "section {name} holds {} counters, not {N}",
            b.len() / 8
        );
        let mut out = [0u64; N];
        for (x, c) in out.iter_mut().zip(b.chunks_exact(8)) {
            *x = u64::from_le_bytes(c.try_into().unwrap());
        }
        Ok(out)
    }

    /// Loads section `name` into `m` (a module of the same sizes).
    pub fn module<M: Module>(&self, name: &str, m: M) -> Result<M> {
        let record = ModuleRecord::from_bytes(Bytes::from_bytes_vec(self.bytes(name)?.to_vec()))
            .map_err(|e| anyhow!("section {name}: {e:?}"))?;
        m.try_load_record(record)
            .map_err(|e| anyhow!("section {name} does not fit the network: {e:?}"))
    }

    /// Loads section `name` into the optimizer `o`.
    pub fn optimizer(&self, name: &str, o: ModuleOptimizer) -> Result<ModuleOptimizer> {
        o.from_bytes(Bytes::from_bytes_vec(self.bytes(name)?.to_vec()))
            .map_err(|e| anyhow!("section {name}: {e:?}"))
    }

    /// The RNG saved as section `name`, at its saved position.
    pub fn rng(&self, name: &str) -> Result<ChaCha8Rng> {
        let b = self.bytes(name)?;
        ensure!(b.len() == 32 + 8 + 16, "section {name} is not an RNG state");
        let mut r = ChaCha8Rng::from_seed(b[..32].try_into()?);
        r.set_stream(u64::from_le_bytes(b[32..40].try_into()?));
        r.set_word_pos(u128::from_le_bytes(b[40..56].try_into()?));
        Ok(r)
    }
}

/// Writes `bytes` to `path` atomically and durably: a temporary file, synced, renamed into
/// place, and the folder synced (a crash leaves the old file or the new one, never a mix).
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    let dir = path
        .parent()
        .filter(|d| !d.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let tmp = path.with_extension("tmp");
    let mut file =
        std::fs::File::create(&tmp).with_context(|| format!("creating {}", tmp.display()))?;
    file.write_all(bytes)
        .and_then(|_| file.sync_all())
        .with_context(|| format!("writing {}", tmp.display()))?;
    std::fs::rename(&tmp, path)
        .with_context(|| format!("renaming {} to {}", tmp.display(), path.display()))?;
    std::fs::File::open(dir)
        .and_then(|d| d.sync_all())
        .with_context(|| format!("syncing {}", dir.display()))
}

fn field_at<'a>(body: &'a [u8], at: &mut usize, n: usize) -> Result<&'a [u8]> {
    let Some(s) = at.checked_add(n).and_then(|end| body.get(*at..end)) else {
        bail!("cut short");
    };
    *at += n;
    Ok(s)
}
