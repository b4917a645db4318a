//! The produce and consume work every transport path does alike: the producer writes
//! every byte of a frame (as a renderer does) and the consumer reads every byte (a
//! checksum, as the learner's batch build would), checking the frame is the one its
//! seq names. Timed alone too, so the bench can subtract it from each path's CPU.

use super::clock::thread_cpu_ns;

/// Word 0 of a frame holds its seq; word i > 0 holds `mix(seq) + i·WORD_STEP`, so every
/// word differs between frames and between positions.
const WORD_STEP: u64 = 0xD1B5_4A32_D192_ED03;

/// splitmix64's finaliser: a seq changed in word 0 changes the expected sum of the
/// other words unpredictably, so a corrupted seq cannot go unseen.
fn mix(seq: u64) -> u64 {
    let mut z = seq.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// The smallest frame that can carry its seq.
pub const MIN_FRAME_BYTES: usize = 8;

/// Writes every byte of `frame` with a pattern that depends on `seq` (the renderer's
/// stand-in: one pass of stores over the whole frame).
pub fn fill_frame(frame: &mut [u8], seq: u64) {
    let base = mix(seq);
    let mut words = frame.chunks_exact_mut(8);
    if let Some(first) = words.next() {
        first.copy_from_slice(&seq.to_le_bytes());
    }
    for (i, word) in (&mut words).enumerate() {
        let value = base.wrapping_add((i as u64 + 1).wrapping_mul(WORD_STEP));
        word.copy_from_slice(&value.to_le_bytes());
    }
    for (j, byte) in words.into_remainder().iter_mut().enumerate() {
        *byte = (base as u8).wrapping_add(j as u8);
    }
}

/// Reads every byte of `frame`: the wrapping sum of its little-endian u64 words plus
/// its tail bytes. Any one changed byte changes the sum.
pub fn checksum(frame: &[u8]) -> u64 {
    let (words, tail) = frame.as_chunks::<8>();
    let sum = words
        .iter()
        .fold(0u64, |sum, w| sum.wrapping_add(u64::from_le_bytes(*w)));
    tail.iter()
        .fold(sum, |sum, &b| sum.wrapping_add(u64::from(b)))
}

/// The checksum `fill_frame(_, seq)` gives a frame of `frame_bytes`, in closed form.
pub fn expected_checksum(frame_bytes: usize, seq: u64) -> u64 {
    let words = (frame_bytes / 8) as u64;
    if words == 0 {
        return tail_sum(frame_bytes, seq);
    }
    let base = mix(seq);
    // Σ_{i=1}^{n-1} i = n(n-1)/2, exact in u128 before it wraps to u64.
    let steps = ((u128::from(words) * u128::from(words - 1)) / 2) as u64;
    seq.wrapping_add((words - 1).wrapping_mul(base))
        .wrapping_add(steps.wrapping_mul(WORD_STEP))
        .wrapping_add(tail_sum(frame_bytes, seq))
}

fn tail_sum(frame_bytes: usize, seq: u64) -> u64 {
    let base = mix(seq) as u8;
    (0..frame_bytes % 8)
        .map(|j| u64::from(base.wrapping_add(j as u8)))
        .sum()
}

/// Reads every byte of a received frame; its seq when the content is what
/// `fill_frame` wrote for that seq, `None` for a torn, stale or foreign frame.
pub fn consume_frame(frame: &[u8]) -> Option<u64> {
    let seq = u64::from_le_bytes(*frame.first_chunk::<8>()?);
    (checksum(frame) == expected_checksum(frame.len(), seq)).then_some(seq)
}

/// What a consumer saw of its frames: every byte of each checked, seq gaps counted per
/// source, frames whose content is not their header's seq counted as corrupt.
#[derive(Debug, Default, Clone)]
pub struct Tally {
    next_seq: Vec<u64>,
    pub frames_checked: u64,
    pub bytes_checked: u64,
    pub lost: u64,
    pub corrupt: u64,
}

impl Tally {
    pub fn new(sources: usize) -> Tally {
        Tally {
            next_seq: vec![0; sources],
            ..Tally::default()
        }
    }

    /// Consumes frame `seq` of `source` (its header's seq): reads every byte.
    pub fn check(&mut self, source: usize, seq: u64, frame: &[u8]) {
        if let Some(next) = self.next_seq.get_mut(source) {
            self.lost += seq.saturating_sub(*next);
            *next = seq + 1;
        }
        self.corrupt += u64::from(consume_frame(frame) != Some(seq));
        self.frames_checked += 1;
        self.bytes_checked += frame.len() as u64;
    }

    /// Adds another consumer's counts (the socket path has one reader per source).
    pub fn absorb(&mut self, other: &Tally) {
        self.frames_checked += other.frames_checked;
        self.bytes_checked += other.bytes_checked;
        self.lost += other.lost;
        self.corrupt += other.corrupt;
    }
}

/// Frames in flight in a stream: the work alone cycles through this many buffers, so
/// (as in a stream, and unlike one buffer filled over and over) a frame is not still in
/// this core's cache when it is next written or read. About an iceoryx2 publisher's pool.
pub const RING_FRAMES: usize = 16;

/// The produce and consume work of one frame timed alone (no transport): CPU µs of
/// this thread (`/proc/thread-self/schedstat`, so preemption on a loaded host is not
/// counted).
#[derive(Debug, Clone, Copy, Default, serde::Serialize)]
pub struct WorkAlone {
    pub produce_us_per_frame: f64,
    pub consume_us_per_frame: f64,
    pub frames: u64,
}

/// Fills `frames` frames of `frame_bytes` in a ring of `RING_FRAMES` buffers, then
/// checksums as many, in this thread. The buffers are touched first, so page faults
/// are not counted as work.
pub fn time_work_alone(frame_bytes: usize, frames: u64) -> WorkAlone {
    let mut ring: Vec<Vec<u8>> = (0..RING_FRAMES).map(|_| vec![0u8; frame_bytes]).collect();
    for frame in &mut ring {
        fill_frame(frame, u64::MAX);
    }
    let cpu0 = thread_cpu_ns();
    for seq in 0..frames {
        let frame = &mut ring[seq as usize % RING_FRAMES];
        fill_frame(std::hint::black_box(frame), seq);
    }
    let cpu1 = thread_cpu_ns();
    let mut good = 0u64;
    for seq in 0..frames {
        let frame = &ring[seq as usize % RING_FRAMES];
        good += u64::from(consume_frame(std::hint::black_box(frame)).is_some());
    }
    let cpu2 = thread_cpu_ns();
    std::hint::black_box(good);
    let n = frames.max(1) as f64;
    WorkAlone {
        produce_us_per_frame: cpu1.saturating_sub(cpu0) as f64 / 1000.0 / n,
        consume_us_per_frame: cpu2.saturating_sub(cpu1) as f64 / 1000.0 / n,
        frames,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_filled_frame_checks_out_as_its_seq() {
        for len in [8, 9, 15, 64, 12_288, 921_600] {
            let mut frame = vec![0u8; len];
            for seq in [0, 1, 7, 255, 1 << 40, u64::MAX] {
                fill_frame(&mut frame, seq);
                assert_eq!(checksum(&frame), expected_checksum(len, seq), "len {len}");
                assert_eq!(consume_frame(&frame), Some(seq), "len {len} seq {seq}");
            }
        }
    }

    #[test]
    fn the_fill_writes_every_byte_and_depends_on_seq() {
        let len = 4099;
        let mut a = vec![0u8; len];
        let mut b = vec![0u8; len];
        fill_frame(&mut a, 3);
        fill_frame(&mut b, 4);
        assert_ne!(a, b);
        // Every word and the tail differ between two seqs: the whole frame is written.
        for (i, (wa, wb)) in a.chunks(8).zip(b.chunks(8)).enumerate() {
            assert_ne!(wa, wb, "word {i} is the same for seq 3 and 4");
        }
        let mut stale = vec![0xAAu8; len];
        fill_frame(&mut stale, 3);
        assert_eq!(stale, a, "the fill leaves no byte of an earlier frame");
    }

    #[test]
    fn the_checksum_detects_any_changed_byte() {
        let len = 1003;
        let mut frame = vec![0u8; len];
        fill_frame(&mut frame, 42);
        for i in 0..len {
            for delta in [1u8, 0x80, 0xFF] {
                frame[i] = frame[i].wrapping_add(delta);
                assert_eq!(consume_frame(&frame), None, "byte {i} +{delta}");
                frame[i] = frame[i].wrapping_sub(delta);
            }
        }
        assert_eq!(consume_frame(&frame), Some(42));
    }

    #[test]
    fn a_frame_of_another_seq_or_too_short_is_refused() {
        let mut frame = vec![0u8; 256];
        fill_frame(&mut frame, 9);
        frame[..8].copy_from_slice(&10u64.to_le_bytes());
        assert_eq!(consume_frame(&frame), None);
        assert_eq!(consume_frame(&[1, 2, 3]), None);
    }

    #[test]
    fn the_fill_is_the_numpy_baselines() {
        // Printed by `benches/vectorenv_pipe.py`'s Frame(17, 59).fill(42).
        let mut frame = vec![0u8; 3009];
        fill_frame(&mut frame, 42);
        assert_eq!(
            frame[..24],
            [
                0x2a, 0, 0, 0, 0, 0, 0, 0, 0x98, 0x5b, 0x7e, 0x01, 0x59, 0x7c, 0x8c, 0x8f, 0x9b,
                0x48, 0x11, 0xd3, 0x8b, 0xc6, 0x41, 0x61
            ]
        );
        assert_eq!(checksum(&frame), 13_817_053_461_711_014_702);
    }

    #[test]
    fn the_tally_counts_gaps_and_corrupt_frames() {
        let mut frame = vec![0u8; 64];
        let mut tally = Tally::new(2);
        for seq in [0, 1, 3] {
            fill_frame(&mut frame, seq);
            tally.check(0, seq, &frame);
        }
        fill_frame(&mut frame, 5);
        tally.check(1, 0, &frame);
        assert_eq!(
            (
                tally.frames_checked,
                tally.bytes_checked,
                tally.lost,
                tally.corrupt
            ),
            (4, 256, 1, 1)
        );
    }

    #[test]
    fn the_work_alone_is_timed_per_frame() {
        let w = time_work_alone(4096, 16);
        assert_eq!(w.frames, 16);
        assert!(w.produce_us_per_frame > 0.0 && w.consume_us_per_frame > 0.0);
    }
}
