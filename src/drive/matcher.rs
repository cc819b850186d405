//! Frames of several cameras into frame sets by timestamp.
//!
//! Frames arrive in (roughly) time order. The earliest pending frame is the *anchor*; once
//! the stream has moved more than a window past it (or too many frames wait), it is decided:
//! if every camera has a pending frame within `tolerance` of the anchor, the earliest of each
//! makes a set (its timestamp is the anchor's); otherwise the anchor frame alone is dropped as
//! unmatched. The rule depends only on the frames, so every run (and every shard) of the same
//! recording numbers its sets the same.

use std::collections::VecDeque;
use std::path::PathBuf;

/// One camera frame of a recording.
#[derive(Debug, Clone, PartialEq)]
pub struct Frame {
    /// Index into the recording's camera list.
    pub camera: usize,
    pub timestamp_ns: i64,
    pub payload: Payload,
}

/// A frame's image (encoded, raw, or a file to read), or why there is none.
#[derive(Debug, Clone, PartialEq)]
pub enum Payload {
    /// JPEG or PNG.
    Bytes(Vec<u8>),
    /// A raw camera frame (NV12, YUYV, UYVY, RGB8, BGR8), laid out as `layout` says (checked
    /// against the bytes when it is prepared).
    Raw {
        layout: crate::engine::preprocess::RawLayout,
        data: Vec<u8>,
    },
    /// An image file, read when its set is processed (sets of other shards are never read).
    File(PathBuf),
    /// The message did not hold an image: counted with the corrupt frames.
    Bad(String),
}

/// One frame set: a frame of every camera, in camera order.
#[derive(Debug, Clone, PartialEq)]
pub struct MatchedSet {
    /// 0, 1, 2, … in time order within the recording.
    pub index: u64,
    pub timestamp_ns: i64,
    pub frames: Vec<Frame>,
}

/// At most this many frames wait for their set; past it the anchor is decided at once (a
/// camera far ahead of the others cannot make the matcher hold the whole recording).
pub const MAX_PENDING_FRAMES: usize = 256;

pub struct Matcher {
    pending: Vec<VecDeque<Frame>>,
    tolerance_ns: i64,
    latest_ns: i64,
    next_index: u64,
    /// Frames that found no set, by camera.
    pub unmatched: Vec<u64>,
}

impl Matcher {
    pub fn new(cameras: usize, tolerance_ns: i64) -> Matcher {
        Matcher {
            pending: vec![VecDeque::new(); cameras],
            tolerance_ns: tolerance_ns.max(0),
            latest_ns: i64::MIN,
            next_index: 0,
            unmatched: vec![0; cameras],
        }
    }

    /// The index the next set will get.
    pub fn next_index(&self) -> u64 {
        self.next_index
    }

    /// Adds a frame; returns the sets it completed (in order).
    pub fn push(&mut self, frame: Frame) -> Vec<MatchedSet> {
        let Some(q) = self.pending.get_mut(frame.camera) else {
            return Vec::new();
        };
        self.latest_ns = self.latest_ns.max(frame.timestamp_ns);
        // Keep each camera's queue in time order (a late frame goes into its place).
        let at = q.partition_point(|f| f.timestamp_ns <= frame.timestamp_ns);
        q.insert(at, frame);
        let mut out = Vec::new();
        while let Some(anchor) = self.anchor() {
            let window = self.tolerance_ns.saturating_mul(2);
            let ripe = self.latest_ns.saturating_sub(anchor) > window
                || self.pending.iter().map(VecDeque::len).sum::<usize>() > MAX_PENDING_FRAMES;
            if !ripe {
                break;
            }
            out.extend(self.decide(anchor));
        }
        out
    }

    /// Decides every frame still pending (the end of the recording).
    pub fn finish(&mut self) -> Vec<MatchedSet> {
        let mut out = Vec::new();
        while let Some(anchor) = self.anchor() {
            out.extend(self.decide(anchor));
        }
        out
    }

    fn anchor(&self) -> Option<i64> {
        self.pending
            .iter()
            .filter_map(|q| q.front().map(|f| f.timestamp_ns))
            .min()
    }

    fn decide(&mut self, anchor: i64) -> Option<MatchedSet> {
        let limit = anchor.saturating_add(self.tolerance_ns);
        let complete = self
            .pending
            .iter()
            .all(|q| q.front().is_some_and(|f| f.timestamp_ns <= limit));
        if complete {
            let frames = self
                .pending
                .iter_mut()
                .filter_map(|q| q.pop_front())
                .collect();
            let set = MatchedSet {
                index: self.next_index,
                timestamp_ns: anchor,
                frames,
            };
            self.next_index += 1;
            return Some(set);
        }
        for (c, q) in self.pending.iter_mut().enumerate() {
            if q.front().is_some_and(|f| f.timestamp_ns == anchor) {
                q.pop_front();
                self.unmatched[c] += 1;
                break;
            }
        }
        None
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    fn f(camera: usize, ms: i64) -> Frame {
        Frame {
            camera,
            timestamp_ns: ms * 1_000_000,
            payload: Payload::Bytes(Vec::new()),
        }
    }

    fn run(m: &mut Matcher, frames: Vec<Frame>) -> Vec<MatchedSet> {
        let mut out: Vec<MatchedSet> = frames.into_iter().flat_map(|x| m.push(x)).collect();
        out.extend(m.finish());
        out
    }

    #[test]
    fn sets_within_tolerance_and_unmatched_frames() {
        let mut m = Matcher::new(2, 10_000_000);
        // 0 ms: both cameras (3 ms apart); 100 ms: camera 1 missing; 200 ms: both, out of order.
        let sets = run(
            &mut m,
            vec![f(0, 0), f(1, 3), f(0, 100), f(1, 204), f(0, 200)],
        );
        assert_eq!(sets.len(), 2);
        assert_eq!(sets[0].index, 0);
        assert_eq!(sets[0].timestamp_ns, 0);
        assert_eq!(
            sets[0].frames.iter().map(|x| x.camera).collect::<Vec<_>>(),
            [0, 1]
        );
        assert_eq!(sets[1].index, 1);
        assert_eq!(sets[1].timestamp_ns, 200_000_000);
        assert_eq!(sets[1].frames[1].timestamp_ns, 204_000_000);
        assert_eq!(m.unmatched, [1, 0]);
    }

    #[test]
    fn frames_too_far_apart_are_not_a_set() {
        let mut m = Matcher::new(2, 10_000_000);
        let sets = run(&mut m, vec![f(0, 0), f(1, 11)]);
        assert!(sets.is_empty());
        assert_eq!(m.unmatched, [1, 1]);
    }

    #[test]
    fn one_silent_camera_keeps_memory_bounded() {
        let mut m = Matcher::new(2, 10_000_000);
        for i in 0..10_000 {
            assert!(m.push(f(0, i * 33)).is_empty());
            assert!(m.pending.iter().map(VecDeque::len).sum::<usize>() <= MAX_PENDING_FRAMES);
        }
        m.finish();
        assert_eq!(m.unmatched, [10_000, 0]);
    }

    #[test]
    fn the_same_frames_give_the_same_sets_in_any_arrival_order_within_the_window() {
        let frames = |rev: bool| {
            let mut v = Vec::new();
            for k in 0..20 {
                let mut pair = vec![f(0, k * 100), f(1, k * 100 + 2)];
                if rev {
                    pair.reverse();
                }
                v.extend(pair);
            }
            v
        };
        let a = run(&mut Matcher::new(2, 5_000_000), frames(false));
        let b = run(&mut Matcher::new(2, 5_000_000), frames(true));
        assert_eq!(a.len(), 20);
        assert_eq!(a, b);
    }
}
