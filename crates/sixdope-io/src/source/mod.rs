//! Live frame sources: what a tracker reads from when frames arrive over time (a camera) rather
//! than on demand (a dataset). [`Source`] yields frames in order, each stamped with the instant it
//! was captured, and counts the frames it had to drop because the consumer was busy.
//!
//! - [`ReplaySource`]: a recorded [`Sequence`] replayed as fast as it is consumed (offline use).
//! - [`RealtimeSource`]: a recorded [`Sequence`] released at a fixed wall-clock rate, as a camera
//!   would deliver it: when the consumer asks, it gets the *newest* released frame and every older
//!   undelivered one is dropped. This is how `--realtime FPS` is measured without a camera, and
//!   everything behind a live camera is tested through it.
//! - `RealsenseSource` (cargo feature `realsense`): an Intel RealSense camera through
//!   librealsense2, a thin adapter delivering the same [`SourceFrame`]s.

use std::time::{Duration, Instant};

use sixdope_geom::PinholeCamera;

use crate::{Frame, IoError, Sequence};

#[cfg(feature = "realsense")]
mod realsense;
#[cfg(feature = "realsense")]
pub use realsense::{RealsenseOptions, RealsenseSource};

/// A frame from a [`Source`], with when it was captured (released by the camera).
#[derive(Debug, Clone)]
pub struct SourceFrame {
    /// The decoded frame.
    pub frame: Frame,
    /// Capture instant; `now - captured` is the latency of whatever is done with the frame.
    pub captured: Instant,
}

/// Frames arriving over time.
pub trait Source: Send {
    /// Intrinsics of the frames.
    fn camera(&self) -> PinholeCamera;
    /// The next frame to process: blocks until one is available; `None` at end of stream. An
    /// `Err` is one bad frame (named in the error); the stream goes on after it.
    fn next_frame(&mut self) -> Option<Result<SourceFrame, IoError>>;
    /// Frames released but never delivered because newer ones superseded them.
    fn dropped(&self) -> usize;
    /// Frames released so far (delivered + dropped + pending).
    fn released(&self) -> usize;
}

/// Replays a recorded sequence in order, every frame, as fast as it is consumed.
pub struct ReplaySource {
    seq: Box<dyn Sequence>,
    indices: Vec<usize>,
    next: usize,
}

impl ReplaySource {
    /// Replays the frames of `seq` at `indices` (e.g. a start/end/stride selection), in order.
    pub fn new(seq: Box<dyn Sequence>, indices: Vec<usize>) -> Self {
        Self {
            seq,
            indices,
            next: 0,
        }
    }
}

impl Source for ReplaySource {
    fn camera(&self) -> PinholeCamera {
        self.seq.camera()
    }
    fn next_frame(&mut self) -> Option<Result<SourceFrame, IoError>> {
        let &i = self.indices.get(self.next)?;
        self.next += 1;
        Some(self.seq.frame(i).map(|frame| SourceFrame {
            frame,
            captured: Instant::now(),
        }))
    }
    fn dropped(&self) -> usize {
        0
    }
    fn released(&self) -> usize {
        self.next
    }
}

/// The time between two frames at `fps` frames per second: what [`RealtimeSource::new`] accepts
/// as a rate (a command line can check a rate with it before opening anything). Fails on a
/// non-finite rate, one at or below 0, and one so low that a frame period overflows a
/// [`Duration`] (below about 5e-20 frames per second).
pub fn frame_period(fps: f64) -> Result<Duration, IoError> {
    if !(fps.is_finite() && fps > 0.0) {
        return Err(IoError::Invalid(format!(
            "the rate must be a finite number of frames per second above 0, got {fps}"
        )));
    }
    Duration::try_from_secs_f64(1.0 / fps).map_err(|_| {
        IoError::Invalid(format!(
            "a rate of {fps} frames per second is too low: one frame would take longer than a \
             Duration holds"
        ))
    })
}

/// Releases the frames of a recorded sequence at `fps` frames per wall-clock second, starting at
/// the first call of [`Source::next_frame`]; each call returns the newest released frame not yet
/// delivered (waiting for the next release when there is none) and drops the older ones.
///
/// Frames are decoded when delivered, not when released: a camera hands over raw pixels, so file
/// decoding of frames that are dropped anyway must not load the machine.
pub struct RealtimeSource {
    seq: Box<dyn Sequence>,
    indices: Vec<usize>,
    period: Duration,
    start: Option<Instant>,
    /// Position (in `indices`) of the next frame that may be delivered.
    next: usize,
    dropped: usize,
}

impl RealtimeSource {
    /// Releases `seq`'s frames at `indices` at `fps` frames per second. Fails on a rate that
    /// [`frame_period`] refuses.
    pub fn new(seq: Box<dyn Sequence>, indices: Vec<usize>, fps: f64) -> Result<Self, IoError> {
        Ok(Self {
            seq,
            indices,
            period: frame_period(fps)?,
            start: None,
            next: 0,
            dropped: 0,
        })
    }

    fn released_at(&self, now: Instant) -> usize {
        match self.start {
            None => 0,
            Some(s) => {
                let k = (now.saturating_duration_since(s).as_secs_f64() / self.period.as_secs_f64())
                    .floor() as usize
                    + 1;
                k.min(self.indices.len())
            }
        }
    }
}

impl Source for RealtimeSource {
    fn camera(&self) -> PinholeCamera {
        self.seq.camera()
    }

    fn next_frame(&mut self) -> Option<Result<SourceFrame, IoError>> {
        if self.next >= self.indices.len() {
            return None;
        }
        let start = *self.start.get_or_insert_with(Instant::now);
        let mut released = self.released_at(Instant::now());
        if released <= self.next {
            // Nothing new yet: wait for the release of frame `next`.
            let due = start + self.period.mul_f64(self.next as f64);
            if let Some(wait) = due.checked_duration_since(Instant::now()) {
                std::thread::sleep(wait);
            }
            released = self.released_at(Instant::now()).max(self.next + 1);
        }
        let newest = released - 1;
        self.dropped += newest - self.next;
        self.next = newest + 1;
        let captured = start + self.period.mul_f64(newest as f64);
        Some(
            self.seq
                .frame(self.indices[newest])
                .map(|frame| SourceFrame { frame, captured }),
        )
    }

    fn dropped(&self) -> usize {
        self.dropped
    }

    fn released(&self) -> usize {
        self.released_at(Instant::now()).max(self.next)
    }
}

/// A [`Source`] read as a [`Sequence`] of at most `len` frames, for code that pulls frames by
/// index in increasing order (the tracking pipeline): each [`Sequence::frame`] call takes the
/// source's next frame, whatever index is asked for, and renumbers it to that index. Past the
/// end of the stream it fails with [`IoError::Invalid`].
pub struct SourceSequence {
    name: String,
    source: std::sync::Mutex<Box<dyn Source>>,
    camera: PinholeCamera,
    stems: Vec<String>,
}

impl SourceSequence {
    /// Wraps `source` as a sequence named `name` of `len` frames (stems `000000`, `000001`, ...).
    pub fn new(name: &str, source: Box<dyn Source>, len: usize) -> Self {
        Self {
            name: name.to_string(),
            camera: source.camera(),
            source: std::sync::Mutex::new(source),
            stems: (0..len).map(|i| format!("{i:06}")).collect(),
        }
    }
}

impl Sequence for SourceSequence {
    fn name(&self) -> String {
        self.name.clone()
    }
    fn len(&self) -> usize {
        self.stems.len()
    }
    fn stem(&self, i: usize) -> Option<&str> {
        self.stems.get(i).map(String::as_str)
    }
    fn camera(&self) -> PinholeCamera {
        self.camera
    }
    fn frame(&self, i: usize) -> Result<Frame, IoError> {
        let mut src = self
            .source
            .lock()
            .map_err(|_| IoError::Invalid(format!("{}: source poisoned", self.name)))?;
        match src.next_frame() {
            None => Err(IoError::Invalid(format!(
                "{}: the stream ended before frame {i}",
                self.name
            ))),
            Some(r) => r.map(|sf| {
                let mut f = sf.frame;
                f.index = i;
                f.stem = self
                    .stems
                    .get(i)
                    .cloned()
                    .unwrap_or_else(|| format!("{i:06}"));
                f
            }),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use sixdope_geom::Image;

    struct Tiny(usize);
    impl Sequence for Tiny {
        fn name(&self) -> String {
            "tiny".into()
        }
        fn len(&self) -> usize {
            self.0
        }
        fn stem(&self, _i: usize) -> Option<&str> {
            Some("x")
        }
        fn camera(&self) -> PinholeCamera {
            PinholeCamera::new(10.0, 10.0, 2.0, 2.0, 4, 4).expect("valid")
        }
        fn frame(&self, i: usize) -> Result<Frame, IoError> {
            if i == 3 {
                return Err(IoError::Invalid("frame 3 is corrupt".into()));
            }
            Ok(Frame {
                index: i,
                stem: format!("{i:06}"),
                rgb: Image::filled(4, 4, [0; 3]),
                depth: Image::filled(4, 4, 1.0),
                mask: None,
                camera: self.camera(),
                gt_pose: None,
            })
        }
    }

    #[test]
    fn replay_delivers_every_frame_and_survives_a_bad_one() {
        let mut s = ReplaySource::new(Box::new(Tiny(5)), (0..5).collect());
        let got: Vec<bool> = std::iter::from_fn(|| s.next_frame().map(|r| r.is_ok())).collect();
        assert_eq!(got, [true, true, true, false, true]);
        assert_eq!(s.dropped(), 0);
    }

    #[test]
    fn realtime_drops_frames_when_the_consumer_is_slow() {
        // 200 frames/s for 20 frames = 0.1 s; a consumer needing 12 ms per frame (2.4 periods)
        // sees roughly every third frame and the others are dropped.
        let mut s =
            RealtimeSource::new(Box::new(Tiny(20)), (0..20).collect(), 200.0).expect("valid rate");
        let mut delivered = Vec::new();
        let mut taken = 0;
        while let Some(r) = s.next_frame() {
            taken += 1;
            if let Ok(f) = r {
                delivered.push(f.frame.index);
            }
            std::thread::sleep(Duration::from_millis(12));
        }
        assert!(delivered.windows(2).all(|w| w[0] < w[1]), "{delivered:?}");
        assert!(s.dropped() > 0, "{delivered:?}");
        assert!(taken < 15, "{delivered:?}");
        // Every frame is accounted for: taken (good or bad) or dropped; the last is never dropped.
        assert_eq!(taken + s.dropped(), 20);
        assert_eq!(delivered.last(), Some(&19));
    }

    #[test]
    fn source_sequence_pulls_in_order_and_renumbers() {
        let src = ReplaySource::new(Box::new(Tiny(5)), vec![0, 2, 4]);
        let seq = SourceSequence::new("live", Box::new(src), 4);
        assert_eq!(seq.len(), 4);
        assert_eq!(seq.stem(3), Some("000003"));
        let f = seq.frame(0).expect("first");
        assert_eq!((f.index, f.stem.as_str()), (0, "000000"));
        assert_eq!(seq.frame(1).expect("second").index, 1);
        assert_eq!(seq.frame(2).expect("third").index, 2);
        // Three recorded frames only: the fourth read reports the end of the stream.
        let e = seq.frame(3).expect_err("ended");
        assert!(e.to_string().contains("ended before frame 3"), "{e}");
    }

    #[test]
    fn realtime_keeps_every_frame_for_a_fast_consumer_and_paces_it() {
        // 20 frames/s: a 50 ms period leaves a loaded CI machine ample slack.
        let mut s = RealtimeSource::new(Box::new(Tiny(3)), vec![0, 1, 2], 20.0).expect("rate");
        let t0 = Instant::now();
        let n = std::iter::from_fn(|| s.next_frame()).count();
        assert_eq!(n, 3);
        assert_eq!(s.dropped(), 0);
        // Frame 2 is released 100 ms after frame 0.
        assert!(t0.elapsed() >= Duration::from_millis(99));
        assert!(RealtimeSource::new(Box::new(Tiny(1)), vec![0], 0.0).is_err());
        assert!(RealtimeSource::new(Box::new(Tiny(1)), vec![0], f64::NAN).is_err());
        // A rate whose frame period overflows a Duration is refused, not a panic.
        assert!(RealtimeSource::new(Box::new(Tiny(1)), vec![0], 1e-300).is_err());
        assert_eq!(frame_period(40.0).ok(), Some(Duration::from_millis(25)));
    }
}
