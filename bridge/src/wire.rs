//! What a bridge puts on the network: one Zenoh payload per iceoryx2 message, the message's
//! own `#[repr(C)]` header byte for byte followed by its payload, behind a small envelope.
//!
//! ```text
//! envelope: magic "RXB1" (4 bytes) | sent_ns u64 (the sending bridge's CLOCK_MONOTONIC)
//! record:   RecordHeader (136 bytes) | segments, f32 little-endian
//! weights:  WeightsHeader (56 bytes) | blob
//! control:  ControlMsg (72 bytes)
//! chunk request:  ChunkRequestHeader | obs ++ prefix (++ noise), f32
//! chunk response: ChunkResponseHeader | chunks ++ noise, f32 (empty unless status Ok)
//! ```
//!
//! Headers travel unchanged (sender, sequence number, incarnation, policy version) except their
//! `CLOCK_MONOTONIC` stamps, which mean nothing on another host: the receiving bridge moves them
//! onto its own clock by the time since the sending bridge sent (transit counted as zero).
//! Both hosts must be little-endian (every machine rtexpo runs on is). A payload that does not
//! decode is refused with the reason ([`Refused`]); the local receivers check the rest again.

use rtexpo_ipc::{
    ChunkRequestHeader, ChunkResponseHeader, ControlMsg, MAX_SEGMENTS, MsgHeader, MsgKind,
    RecordHeader, WeightsHeader, now_ns,
};

const MAGIC: &[u8; 4] = b"RXB1";
const ENVELOPE: usize = 12;

/// Why a payload from the network was refused.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Refused(pub String);

impl std::fmt::Display for Refused {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

fn refuse<T>(why: impl Into<String>) -> Result<T, Refused> {
    Err(Refused(why.into()))
}

/// A `#[repr(C)]` header made only of integers and floats, without padding, so that every byte
/// string of its size is a valid value.
///
/// # Safety
/// Implement only for such types (the size checks below pin the layouts).
unsafe trait Pod: Copy + 'static {}
// SAFETY: all five are #[repr(C)] structs of u32/u64/f32/f64 fields and arrays of them, laid
// out without padding (their sizes are asserted in rtexpo-ipc and here).
unsafe impl Pod for RecordHeader {}
unsafe impl Pod for WeightsHeader {}
unsafe impl Pod for ControlMsg {}
unsafe impl Pod for ChunkRequestHeader {}
unsafe impl Pod for ChunkResponseHeader {}
const _: () = assert!(std::mem::size_of::<RecordHeader>() == 136);
const _: () = assert!(std::mem::size_of::<WeightsHeader>() == 56);
const _: () = assert!(std::mem::size_of::<ControlMsg>() == 72);

fn put_pod<T: Pod>(out: &mut Vec<u8>, v: &T) {
    // SAFETY: T is Pod (no padding), so all its bytes are initialized.
    let bytes = unsafe { std::slice::from_raw_parts((v as *const T).cast::<u8>(), size_of::<T>()) };
    out.extend_from_slice(bytes);
}

fn get_pod<T: Pod>(bytes: &[u8]) -> Option<T> {
    (bytes.len() >= size_of::<T>())
        // SAFETY: enough bytes; every bit pattern is a valid T (Pod); unaligned read.
        .then(|| unsafe { std::ptr::read_unaligned(bytes.as_ptr().cast::<T>()) })
}

fn envelope(capacity: usize) -> Vec<u8> {
    let mut out = Vec::with_capacity(ENVELOPE + capacity);
    out.extend_from_slice(MAGIC);
    out.extend_from_slice(&now_ns().to_le_bytes());
    out
}

fn put_floats(out: &mut Vec<u8>, v: &[f32]) {
    for x in v {
        out.extend_from_slice(&x.to_le_bytes());
    }
}

fn floats(bytes: &[u8]) -> Result<Vec<f32>, Refused> {
    if !bytes.len().is_multiple_of(4) {
        return refuse(format!(
            "{} payload bytes are not whole floats",
            bytes.len()
        ));
    }
    Ok(bytes
        .chunks_exact(4)
        .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
        .collect())
}

/// Opens the envelope: (nanoseconds to add to the sender's stamps, the rest).
fn open(bytes: &[u8]) -> Result<(i64, &[u8]), Refused> {
    if bytes.len() < ENVELOPE || &bytes[..4] != MAGIC {
        return refuse(format!(
            "not a bridge message ({} bytes, no \"RXB1\" envelope)",
            bytes.len()
        ));
    }
    let sent = u64::from_le_bytes(bytes[4..12].try_into().expect("8 bytes"));
    Ok((now_ns() as i64 - sent as i64, &bytes[ENVELOPE..]))
}

fn header<'a, T: Pod>(rest: &'a [u8], what: &str) -> Result<(T, &'a [u8]), Refused> {
    match get_pod::<T>(rest) {
        Some(h) => Ok((h, &rest[size_of::<T>()..])),
        None => refuse(format!(
            "{what}: {} bytes, shorter than its {}-byte header",
            rest.len(),
            size_of::<T>()
        )),
    }
}

fn rebase(stamp: u64, shift: i64) -> u64 {
    (stamp as i64).saturating_add(shift).max(0) as u64
}

fn check_msg(m: &MsgHeader, kind: MsgKind, what: &str) -> Result<(), Refused> {
    m.check(kind).map_err(|r| Refused(format!("{what}: {r}")))
}

/// A record (header + segments) for the network.
pub fn encode_record(h: &RecordHeader, data: &[f32]) -> Vec<u8> {
    let mut out = envelope(size_of::<RecordHeader>() + 4 * data.len());
    put_pod(&mut out, h);
    put_floats(&mut out, data);
    out
}

/// A record from the network, its lengths checked against `max_floats`.
pub fn decode_record(bytes: &[u8], max_floats: usize) -> Result<(RecordHeader, Vec<f32>), Refused> {
    let (shift, rest) = open(bytes)?;
    let (mut h, rest) = header::<RecordHeader>(rest, "record")?;
    check_msg(&h.msg, MsgKind::Record, "record")?;
    let n = h.n_segments as usize;
    if n > MAX_SEGMENTS {
        return refuse(format!("record: {n} segments, at most {MAX_SEGMENTS}"));
    }
    let total: usize = h.segment_lens[..n].iter().map(|&l| l as usize).sum();
    let data = floats(rest)?;
    if total != data.len() || total > max_floats {
        return refuse(format!(
            "record: {} floats, its segment lengths sum to {total} (at most {max_floats})",
            data.len()
        ));
    }
    h.msg.stamp_ns = rebase(h.msg.stamp_ns, shift);
    Ok((h, data))
}

/// Weights (header + blob) for the network.
pub fn encode_weights(h: &WeightsHeader, blob: &[u8]) -> Vec<u8> {
    let mut out = envelope(size_of::<WeightsHeader>() + blob.len());
    put_pod(&mut out, h);
    out.extend_from_slice(blob);
    out
}

/// Weights from the network: (header, where the blob starts in `bytes`).
pub fn decode_weights(bytes: &[u8], max_bytes: usize) -> Result<(WeightsHeader, usize), Refused> {
    let (shift, rest) = open(bytes)?;
    let (mut h, blob) = header::<WeightsHeader>(rest, "weights")?;
    check_msg(&h.msg, MsgKind::Weights, "weights")?;
    if h.len_bytes != blob.len() as u64 || blob.len() > max_bytes {
        return refuse(format!(
            "weights: {} bytes, header says {} (at most {max_bytes})",
            blob.len(),
            h.len_bytes
        ));
    }
    h.msg.stamp_ns = rebase(h.msg.stamp_ns, shift);
    Ok((h, bytes.len() - blob.len()))
}

/// A control message for the network.
pub fn encode_control(m: &ControlMsg) -> Vec<u8> {
    let mut out = envelope(size_of::<ControlMsg>());
    put_pod(&mut out, m);
    out
}

/// A control message from the network.
pub fn decode_control(bytes: &[u8]) -> Result<ControlMsg, Refused> {
    let (shift, rest) = open(bytes)?;
    let (mut m, extra) = header::<ControlMsg>(rest, "control message")?;
    if !extra.is_empty() {
        return refuse(format!("control message: {} bytes too many", extra.len()));
    }
    check_msg(&m.msg, MsgKind::Control, "control message")?;
    if m.command().is_none() {
        return refuse(format!("control message: unknown command {}", m.command));
    }
    m.msg.stamp_ns = rebase(m.msg.stamp_ns, shift);
    Ok(m)
}

/// A chunk request (header + obs ++ prefix ++ noise) for the network.
pub fn encode_chunk_request(h: &ChunkRequestHeader, payload: &[&[f32]]) -> Vec<u8> {
    let len: usize = payload.iter().map(|p| p.len()).sum();
    let mut out = envelope(size_of::<ChunkRequestHeader>() + 4 * len);
    put_pod(&mut out, h);
    for p in payload {
        put_floats(&mut out, p);
    }
    out
}

/// A chunk request from the network (the inference server checks its shape and values).
pub fn decode_chunk_request(
    bytes: &[u8],
    max_floats: usize,
) -> Result<(ChunkRequestHeader, Vec<f32>), Refused> {
    let (shift, rest) = open(bytes)?;
    let (mut h, rest) = header::<ChunkRequestHeader>(rest, "chunk request")?;
    check_msg(&h.msg, MsgKind::ChunkRequest, "chunk request")?;
    let data = floats(rest)?;
    if data.len() > max_floats {
        return refuse(format!(
            "chunk request: {} floats, at most {max_floats}",
            data.len()
        ));
    }
    h.msg.stamp_ns = rebase(h.msg.stamp_ns, shift);
    h.obs_stamp_ns = rebase(h.obs_stamp_ns, shift);
    Ok((h, data))
}

/// A chunk response (header + chunks ++ noise) for the network.
pub fn encode_chunk_response(h: &ChunkResponseHeader, chunks: &[f32], noise: &[f32]) -> Vec<u8> {
    let mut out = envelope(size_of::<ChunkResponseHeader>() + 8 * chunks.len());
    put_pod(&mut out, h);
    put_floats(&mut out, chunks);
    put_floats(&mut out, noise);
    out
}

/// A chunk response from the network: (header, chunks ++ noise), the two halves of equal length.
pub fn decode_chunk_response(bytes: &[u8]) -> Result<(ChunkResponseHeader, Vec<f32>), Refused> {
    let (_, rest) = open(bytes)?;
    let (h, rest) = header::<ChunkResponseHeader>(rest, "chunk response")?;
    check_msg(&h.msg, MsgKind::ChunkResponse, "chunk response")?;
    let data = floats(rest)?;
    if !data.len().is_multiple_of(2) {
        return refuse(format!(
            "chunk response: {} floats, not chunks and noise of one length",
            data.len()
        ));
    }
    Ok((h, data))
}

#[cfg(test)]
mod tests {
    use super::*;
    use rtexpo_ipc::{ControlCommand, SenderId};

    #[test]
    fn a_record_comes_out_as_it_went_in() {
        let mut h = RecordHeader {
            msg: MsgHeader::new(MsgKind::Record, SenderId::actor(3), 17, 5),
            n_segments: 2,
            incarnation: 99,
            ..Default::default()
        };
        h.segment_lens[0] = 2;
        h.segment_lens[1] = 1;
        let bytes = encode_record(&h, &[1.0, 2.0, 3.0]);
        let (back, data) = decode_record(&bytes, 100).unwrap();
        assert_eq!(data, vec![1.0, 2.0, 3.0]);
        assert_eq!(
            (
                back.msg.sender,
                back.msg.seq,
                back.incarnation,
                back.segment_lens
            ),
            (h.msg.sender, 17, 99, h.segment_lens)
        );
        assert!(decode_record(&bytes[..bytes.len() - 4], 100).is_err());
        assert!(decode_record(&bytes, 2).is_err());
    }

    #[test]
    fn malformed_payloads_are_refused_with_a_reason() {
        assert!(decode_control(b"hello").unwrap_err().0.contains("RXB1"));
        let m = ControlMsg {
            msg: MsgHeader::new(MsgKind::Control, SenderId::learner(), 1, 0),
            command: ControlCommand::Shutdown as u32,
            ..Default::default()
        };
        let good = encode_control(&m);
        assert_eq!(
            decode_control(&good).unwrap().command(),
            Some(ControlCommand::Shutdown)
        );
        let mut bad = good.clone();
        bad[ENVELOPE + 40] = 77; // the command
        assert!(
            decode_control(&bad)
                .unwrap_err()
                .0
                .contains("unknown command")
        );
        let mut long = good;
        long.push(0);
        assert!(decode_control(&long).is_err());
        assert!(decode_weights(&encode_control(&m), 10).is_err());
    }
}
