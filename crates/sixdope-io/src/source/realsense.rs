//! Intel RealSense camera as a [`Source`] (cargo feature `realsense`), through librealsense2 and
//! the `realsense-rust` binding.
//!
//! Thin by design: it streams colour (RGB8) and depth (Z16) at the same resolution, aligns depth
//! to colour with librealsense's `align` block, and converts each pair into a [`Frame`] (depth
//! in metres, 0 = no reading) with the colour stream's intrinsics as a [`PinholeCamera`]. Lens
//! distortion is ignored (RealSense colour streams report a near-zero Brown-Conrady model).
//!
//! The camera runs on its own thread, which owns every librealsense object (they are not all
//! `Send`); it overwrites a one-frame slot, so [`Source::next_frame`] always returns the newest
//! frame and every frame superseded before it was taken counts as dropped, as with
//! [`super::RealtimeSource`]. Everything behind this adapter is tested with recorded frames
//! through that source; this file alone needs a camera.

use std::sync::mpsc;
use std::sync::{Arc, Condvar, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use realsense_rust::{
    config::Config,
    context::Context,
    frame::{ColorFrame, DepthFrame, PixelKind},
    kind::{Rs2Format, Rs2StreamKind},
    pipeline::InactivePipeline,
    processing_blocks::align::Align,
};
use sixdope_geom::{Image, PinholeCamera};

use super::{Source, SourceFrame};
use crate::{Frame, IoError};

/// Stream settings of a [`RealsenseSource`].
#[derive(Debug, Clone)]
pub struct RealsenseOptions {
    /// Image width in pixels (colour and aligned depth).
    pub width: usize,
    /// Image height in pixels.
    pub height: usize,
    /// Frame rate in frames per second (one the camera supports at that size, e.g. 30).
    pub fps: usize,
    /// How long to wait for a frame set before reporting a timeout.
    pub timeout: Duration,
    /// Stop after this many frames (`None`: until the camera fails or the source is dropped).
    pub max_frames: Option<usize>,
}

impl Default for RealsenseOptions {
    /// 640x480 at 30 frames per second, 5 s timeout, unbounded.
    fn default() -> Self {
        Self {
            width: 640,
            height: 480,
            fps: 30,
            timeout: Duration::from_secs(5),
            max_frames: None,
        }
    }
}

/// What the camera thread hands over.
#[derive(Default)]
struct Slot {
    /// Newest undelivered frame (or error).
    pending: Option<Result<SourceFrame, IoError>>,
    released: usize,
    dropped: usize,
    /// The camera thread has stopped (end of stream or fatal error already in `pending`).
    done: bool,
    /// The consumer has gone: the camera thread stops.
    stop: bool,
}

type Shared = Arc<(Mutex<Slot>, Condvar)>;

/// An Intel RealSense RGB-D camera delivering colour + depth aligned to colour.
pub struct RealsenseSource {
    camera: PinholeCamera,
    shared: Shared,
    thread: Option<JoinHandle<()>>,
}

impl RealsenseSource {
    /// Opens the first connected RealSense device and starts streaming. Fails with a clear
    /// [`IoError::Invalid`] when librealsense cannot start, no device is connected, the stream
    /// settings are not supported, or no intrinsics can be read.
    pub fn open(opts: &RealsenseOptions) -> Result<Self, IoError> {
        let shared: Shared = Arc::new((Mutex::new(Slot::default()), Condvar::new()));
        let (ready_tx, ready_rx) = mpsc::channel::<Result<PinholeCamera, IoError>>();
        let thread_shared = Arc::clone(&shared);
        let o = opts.clone();
        let thread = std::thread::Builder::new()
            .name("realsense".into())
            .spawn(move || camera_thread(&o, &thread_shared, &ready_tx))
            .map_err(|e| IoError::Invalid(format!("realsense: cannot start camera thread: {e}")))?;
        let camera = match ready_rx.recv() {
            Ok(Ok(c)) => c,
            Ok(Err(e)) => {
                let _ = thread.join();
                return Err(e);
            }
            Err(_) => {
                let _ = thread.join();
                return Err(IoError::Invalid(
                    "realsense: the camera thread stopped before streaming".into(),
                ));
            }
        };
        Ok(Self {
            camera,
            shared,
            thread: Some(thread),
        })
    }
}

fn rs_err(what: &str, e: impl std::fmt::Display) -> IoError {
    IoError::Invalid(format!("realsense: {what}: {e}"))
}

/// Starts the pipeline; returns it, the aligner and the colour intrinsics.
fn start(
    o: &RealsenseOptions,
) -> Result<
    (
        realsense_rust::pipeline::ActivePipeline,
        Align,
        PinholeCamera,
    ),
    IoError,
> {
    let context = Context::new().map_err(|e| rs_err("cannot create a librealsense context", e))?;
    let devices = context.query_devices(std::collections::HashSet::new());
    if devices.is_empty() {
        return Err(IoError::Invalid(
            "realsense: no RealSense device found (is it plugged in, and readable by this user? \
             Intel's udev rules or root are needed for USB access)"
                .into(),
        ));
    }
    let pipeline =
        InactivePipeline::try_from(&context).map_err(|e| rs_err("cannot create a pipeline", e))?;
    let mut config = Config::new();
    config
        .enable_stream(
            Rs2StreamKind::Color,
            None,
            o.width,
            o.height,
            Rs2Format::Rgb8,
            o.fps,
        )
        .map_err(|e| rs_err("cannot enable the colour stream", e))?
        .enable_stream(
            Rs2StreamKind::Depth,
            None,
            o.width,
            o.height,
            Rs2Format::Z16,
            o.fps,
        )
        .map_err(|e| rs_err("cannot enable the depth stream", e))?;
    if !pipeline.can_resolve(&config) {
        return Err(IoError::Invalid(format!(
            "realsense: the device does not offer colour RGB8 + depth Z16 at {}x{} and {} fps",
            o.width, o.height, o.fps
        )));
    }
    let active = pipeline
        .start(Some(config))
        .map_err(|e| rs_err("cannot start streaming", e))?;
    let profile = active
        .profile()
        .streams()
        .iter()
        .find(|s| s.kind() == Rs2StreamKind::Color)
        .ok_or_else(|| IoError::Invalid("realsense: the pipeline has no colour stream".into()))?;
    let k = profile
        .intrinsics()
        .map_err(|e| rs_err("cannot read the colour intrinsics", e))?;
    let camera = PinholeCamera::new(
        f64::from(k.fx()),
        f64::from(k.fy()),
        f64::from(k.ppx()),
        f64::from(k.ppy()),
        k.width(),
        k.height(),
    )
    .map_err(|e| rs_err("invalid colour intrinsics", e))?;
    let align =
        Align::new(Rs2StreamKind::Color, 1).map_err(|e| rs_err("cannot create the aligner", e))?;
    Ok((active, align, camera))
}

/// Converts an aligned colour + depth pair into a [`Frame`].
fn convert(
    color: &ColorFrame,
    depth: &DepthFrame,
    camera: &PinholeCamera,
    index: usize,
) -> Result<Frame, IoError> {
    let (w, h) = (color.width(), color.height());
    if (depth.width(), depth.height()) != (w, h) || (w, h) != (camera.width, camera.height) {
        return Err(IoError::Invalid(format!(
            "realsense: frame {index}: colour {w}x{h}, aligned depth {}x{}, intrinsics {}x{} differ",
            depth.width(),
            depth.height(),
            camera.width,
            camera.height
        )));
    }
    let scale = depth
        .depth_units()
        .map_err(|e| rs_err("cannot read the depth scale", e))?;
    let mut rgb = Image::filled(w, h, [0u8; 3]);
    let mut d = Image::filled(w, h, 0.0f32);
    for v in 0..h {
        for u in 0..w {
            if let Some(PixelKind::Rgb8 { r, g, b }) = color.get(u, v) {
                rgb.as_mut_slice()[v * w + u] = [*r, *g, *b];
            }
            if let Some(PixelKind::Z16 { depth: z }) = depth.get(u, v) {
                d.as_mut_slice()[v * w + u] = f32::from(*z) * scale;
            }
        }
    }
    Ok(Frame {
        index,
        stem: format!("{index:06}"),
        rgb,
        depth: d,
        mask: None,
        camera: *camera,
        gt_pose: None,
    })
}

fn camera_thread(
    o: &RealsenseOptions,
    shared: &Shared,
    ready: &mpsc::Sender<Result<PinholeCamera, IoError>>,
) {
    let (mut active, mut align, camera) = match start(o) {
        Ok(x) => x,
        Err(e) => {
            let _ = ready.send(Err(e));
            return;
        }
    };
    let _ = ready.send(Ok(camera));
    let (lock, cv) = &**shared;
    let mut index = 0usize;
    loop {
        if o.max_frames.is_some_and(|m| index >= m) {
            break;
        }
        if lock.lock().map(|s| s.stop).unwrap_or(true) {
            break;
        }
        let item = active
            .wait(Some(o.timeout))
            .map_err(|e| {
                rs_err(
                    &format!("no frame set within {:.1} s", o.timeout.as_secs_f64()),
                    e,
                )
            })
            .and_then(|set| {
                let captured = Instant::now();
                align
                    .queue(set)
                    .map_err(|e| rs_err("cannot queue frames for alignment", e))?;
                let aligned = align
                    .wait(o.timeout)
                    .map_err(|e| rs_err("alignment did not finish", e))?;
                let color = aligned.frames_of_type::<ColorFrame>();
                let depth = aligned.frames_of_type::<DepthFrame>();
                match (color.first(), depth.first()) {
                    (Some(c), Some(d)) => Ok(SourceFrame {
                        frame: convert(c, d, &camera, index)?,
                        captured,
                    }),
                    _ => Err(IoError::Invalid(format!(
                        "realsense: frame set {index} lacks colour or depth"
                    ))),
                }
            });
        let fatal = item.is_err();
        let Ok(mut s) = lock.lock() else { break };
        if s.pending.is_some() {
            s.dropped += 1;
        }
        s.pending = Some(item);
        s.released += 1;
        drop(s);
        cv.notify_all();
        index += 1;
        if fatal {
            // A timeout or driver error: report it once and end the stream.
            break;
        }
    }
    if let Ok(mut s) = lock.lock() {
        s.done = true;
    }
    cv.notify_all();
}

impl Source for RealsenseSource {
    fn camera(&self) -> PinholeCamera {
        self.camera
    }

    fn next_frame(&mut self) -> Option<Result<SourceFrame, IoError>> {
        let (lock, cv) = &*self.shared;
        let mut s = lock.lock().ok()?;
        loop {
            if let Some(item) = s.pending.take() {
                return Some(item);
            }
            if s.done {
                return None;
            }
            s = cv.wait(s).ok()?;
        }
    }

    fn dropped(&self) -> usize {
        self.shared.0.lock().map(|s| s.dropped).unwrap_or(0)
    }

    fn released(&self) -> usize {
        self.shared.0.lock().map(|s| s.released).unwrap_or(0)
    }
}

impl Drop for RealsenseSource {
    fn drop(&mut self) {
        if let Ok(mut s) = self.shared.0.lock() {
            s.stop = true;
        }
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}
