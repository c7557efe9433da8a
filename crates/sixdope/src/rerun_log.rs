//! Optional [rerun](https://rerun.io) logging of a tracking run (cargo feature `rerun`, off by
//! default because the rerun SDK is a heavy build).
//!
//! [`RerunLogger`] writes an `.rrd` file ([`RerunLogger::to_file`]) or streams over gRPC to a running
//! viewer ([`RerunLogger::connect`]). View a file with the rerun viewer of the SAME version as the
//! crate (0.36): `pip install rerun-sdk==0.36.3 && rerun run.rrd`; for live viewing start `rerun`
//! first (it listens on `rerun+http://127.0.0.1:9876/proxy`) and pass `--rerun-addr 127.0.0.1:9876`.
//!
//! # Frames and entities
//!
//! The tracker only knows `T_cam_obj` per frame (the camera is not localised in any outer
//! world), so the rerun *world* is the **camera frame** (OpenCV: x right, y down, z forward;
//! metres): the camera stays at the origin and the object moves. That is the same as a
//! "first-camera" world for a static camera, and it puts the measured depth cloud and the object
//! model in one 3D view, so a pose error shows as a misfit between the two. Everything that lives
//! in the object frame (keyframe cameras, splat centres, model points) is logged *under* the
//! object entity, so it follows the estimated pose.
//!
//! | entity | archetype | frame / content |
//! |---|---|---|
//! | `world` | `ViewCoordinates::RDF` (static) | world = camera frame |
//! | `world/camera` | `Pinhole` | intrinsics of the current frame |
//! | `world/camera/rgb` | `Image` (RGB8) | colour frame |
//! | `world/camera/depth` | `DepthImage` (F32, metre = 1) | depth in metres, 0 = invalid |
//! | `world/camera/mask` | `SegmentationImage` (U8, class 1 = object) | object mask |
//! | `world/object` | `Transform3D` + `TransformAxes3D` | `T_cam_obj` (object -> camera) |
//! | `world/object/keyframes/kf_<frame>` | `Transform3D` + `Pinhole` | `T_obj_cam` of a keyframe |
//! | `world/object/points/<name>` | `Points3D` | points in the object frame |
//! | `render/rgb` | `Image` (RGB8) | the field's render of the current frame |
//! | `timing/ms` | `Scalars` | per-frame wall time, milliseconds |
//! | `status` | `TextLog` | per-frame tracker status (`stem: status`) |
//!
//! All per-frame data is stamped on the sequence timeline [`TIMELINE`] with the frame index.

use std::collections::BTreeSet;
use std::path::Path;
use std::sync::Mutex;
use std::time::Duration;

use anyhow::{Context, bail, ensure};
use nalgebra::{Rotation3, UnitQuaternion};
use sixdope_geom::{CameraInObject, Image, ObjectInCamera, PinholeCamera, Se3, Vec3};

/// Name of the rerun sequence timeline carrying the frame index.
pub const TIMELINE: &str = "frame";

/// Application id of the recordings (what the viewer shows as the app name).
pub const APP_ID: &str = "sixdope";

/// Length of the object's axes in the 3D view, metres (YCB-sized objects are ~0.1-0.2 m).
const OBJECT_AXIS_LENGTH: f32 = 0.1;

/// Distance of the current camera's image plane from its centre in the 3D view, metres.
const CAMERA_PLANE_DISTANCE: f32 = 0.3;

/// Distance of a keyframe frustum's image plane from its centre in the 3D view, metres (small so
/// that the frustums around an object of ~0.1 m stay readable).
const KEYFRAME_PLANE_DISTANCE: f32 = 0.05;

/// Radius of logged 3D points, metres.
const POINT_RADIUS: f32 = 0.002;

/// How long dropping the logger waits for pending data to reach the file or the viewer.
const DROP_FLUSH_TIMEOUT: Duration = Duration::from_secs(10);

/// Logs one tracking run to rerun; see the [module docs](self) for the entity layout and frames.
///
/// All methods take `&self` and stamp their data with the frame index they are given, so calls
/// may come in any order. Dropping the logger flushes pending data (waiting at most 10 s).
pub struct RerunLogger {
    rec: rerun::RecordingStream,
    /// Frame indices of the keyframe frustums currently shown (to clear the ones dropped).
    keyframes_shown: Mutex<BTreeSet<usize>>,
}

impl RerunLogger {
    /// Records into the `.rrd` file `path` (created or truncated), loadable by rerun 0.36.
    pub fn to_file(path: &Path) -> anyhow::Result<Self> {
        let rec = rerun::RecordingStreamBuilder::new(APP_ID)
            .save(path)
            .with_context(|| format!("cannot create rerun recording {}", path.display()))?;
        Self::with_stream(rec)
    }

    /// Streams over gRPC to a running rerun 0.36 viewer. `addr` is either a full proxy URL
    /// (`rerun+http://127.0.0.1:9876/proxy`), an `http://host:port` URL, `host:port` or a bare
    /// port (`9876`, meaning `127.0.0.1`). The connection is made in the background: if no viewer
    /// listens, data is buffered and logging calls do not fail.
    pub fn connect(addr: &str) -> anyhow::Result<Self> {
        let url = grpc_url(addr)?;
        let rec = rerun::RecordingStreamBuilder::new(APP_ID)
            .connect_grpc_opts(url.clone())
            .with_context(|| format!("cannot connect to the rerun viewer at {url}"))?;
        Self::with_stream(rec)
    }

    fn with_stream(rec: rerun::RecordingStream) -> anyhow::Result<Self> {
        rec.log_static("world", &rerun::ViewCoordinates::RDF())?;
        rec.log_static(
            "world/camera/mask",
            &rerun::AnnotationContext::new([(1u16, "object", rerun::Rgba32::from_rgb(0, 220, 0))]),
        )?;
        Ok(Self {
            rec,
            keyframes_shown: Mutex::new(BTreeSet::new()),
        })
    }

    /// Logs one frame at timeline index `index`: the pinhole `camera` (intrinsics in pixels) with
    /// the colour image `rgb`, the depth image `depth` (metres; non-finite or <= 0 is logged as
    /// 0 = invalid) and the optional object `mask` under it; the estimated pose `t_cam_obj`
    /// (object -> camera, metres) as a transform with axes (when `None`, e.g. the track is lost,
    /// no transform is logged and the last one stays in the view); `status` as a text line
    /// prefixed with `stem`; and the frame's wall time `ms` (milliseconds) as a scalar.
    ///
    /// Errors when an image's size differs from the camera's or rerun rejects the data.
    #[allow(clippy::too_many_arguments)]
    pub fn log_frame(
        &self,
        index: usize,
        stem: &str,
        camera: &PinholeCamera,
        rgb: &Image<[u8; 3]>,
        depth: &Image<f32>,
        mask: Option<&Image<bool>>,
        t_cam_obj: Option<&ObjectInCamera>,
        status: &str,
        ms: f64,
    ) -> anyhow::Result<()> {
        let size = (camera.width, camera.height);
        check_size("colour image", rgb.size(), size, stem)?;
        check_size("depth image", depth.size(), size, stem)?;
        if let Some(m) = mask {
            check_size("mask", m.size(), size, stem)?;
        }
        self.set_frame(index);
        let rec = &self.rec;
        rec.log(
            "world/camera",
            &pinhole(camera).with_image_plane_distance(CAMERA_PLANE_DISTANCE),
        )?;
        rec.log("world/camera/rgb", &rgb_image(rgb))?;
        rec.log("world/camera/depth", &depth_image(depth))?;
        if let Some(m) = mask {
            rec.log("world/camera/mask", &mask_image(m))?;
        }
        if let Some(t) = t_cam_obj {
            ensure!(
                t.se3().is_finite(),
                "frame {stem}: the pose to log is not finite"
            );
            rec.log("world/object", &transform(t.se3()))?;
            rec.log(
                "world/object",
                &rerun::TransformAxes3D::new(OBJECT_AXIS_LENGTH),
            )?;
        }
        rec.log("status", &rerun::TextLog::new(format!("{stem}: {status}")))?;
        if ms.is_finite() {
            rec.log("timing/ms", &rerun::Scalars::single(ms))?;
        }
        Ok(())
    }

    /// Logs the keyframe cameras at timeline index `index`: each `(frame, T_obj_cam)` becomes a
    /// frustum `world/object/keyframes/kf_<frame>` in the object frame (metres) with the
    /// intrinsics of `camera`. Keyframes logged earlier but absent from `keyframes` are cleared
    /// at `index`, so the view always shows the current keyframe set.
    pub fn log_keyframes(
        &self,
        index: usize,
        keyframes: &[(usize, CameraInObject)],
        camera: &PinholeCamera,
    ) -> anyhow::Result<()> {
        self.set_frame(index);
        let rec = &self.rec;
        let mut shown = self
            .keyframes_shown
            .lock()
            .unwrap_or_else(|poisoned| poisoned.into_inner());
        let now: BTreeSet<usize> = keyframes.iter().map(|(f, _)| *f).collect();
        for gone in shown.difference(&now) {
            rec.log(keyframe_path(*gone).as_str(), &rerun::Clear::recursive())?;
        }
        *shown = now;
        for (frame, t_obj_cam) in keyframes {
            ensure!(
                t_obj_cam.se3().is_finite(),
                "keyframe {frame}: the pose to log is not finite"
            );
            let path = keyframe_path(*frame);
            rec.log(path.as_str(), &transform(t_obj_cam.se3()))?;
            rec.log(
                path.as_str(),
                &pinhole(camera).with_image_plane_distance(KEYFRAME_PLANE_DISTANCE),
            )?;
        }
        Ok(())
    }

    /// Logs `points` (object frame, metres; e.g. splat centres or model points) as
    /// `world/object/points/<name>` at timeline index `index`, optionally coloured (RGB, one per
    /// point). Non-finite points are dropped. Errors when `name` is empty or the colours do not
    /// match the points one to one.
    pub fn log_points(
        &self,
        index: usize,
        name: &str,
        points: &[Vec3],
        colors: Option<&[[u8; 3]]>,
    ) -> anyhow::Result<()> {
        if name.trim().is_empty() {
            bail!("rerun point set name is empty");
        }
        if let Some(c) = colors {
            ensure!(
                c.len() == points.len(),
                "point set {name}: {} colours for {} points",
                c.len(),
                points.len()
            );
        }
        let keep: Vec<usize> = (0..points.len())
            .filter(|&i| points[i].iter().all(|x| x.is_finite()))
            .collect();
        let positions: Vec<[f32; 3]> = keep
            .iter()
            .map(|&i| {
                let p = &points[i];
                [p.x as f32, p.y as f32, p.z as f32]
            })
            .collect();
        let mut arch = rerun::Points3D::new(positions).with_radii([POINT_RADIUS]);
        if let Some(c) = colors {
            arch = arch.with_colors(
                keep.iter()
                    .map(|&i| rerun::Color::from_rgb(c[i][0], c[i][1], c[i][2])),
            );
        }
        self.set_frame(index);
        self.rec
            .log(format!("world/object/points/{name}").as_str(), &arch)?;
        Ok(())
    }

    /// Logs the field's render `rgb` of frame `index` as `render/rgb` (its own 2D view, to
    /// compare with `world/camera/rgb`).
    pub fn log_render(&self, index: usize, rgb: &Image<[u8; 3]>) -> anyhow::Result<()> {
        self.set_frame(index);
        self.rec.log("render/rgb", &rgb_image(rgb))?;
        Ok(())
    }

    /// Blocks until everything logged so far has reached the file or the viewer (at most
    /// `timeout`). Errors when the sink failed (e.g. the viewer is unreachable) or timed out.
    pub fn flush(&self, timeout: Duration) -> anyhow::Result<()> {
        self.rec
            .flush_with_timeout(timeout)
            .map_err(|e| anyhow::anyhow!("rerun flush failed: {e}"))
    }

    fn set_frame(&self, index: usize) {
        // A usize frame index beyond i64::MAX cannot occur in practice; saturate to be total.
        let seq = i64::try_from(index).unwrap_or(i64::MAX);
        self.rec.set_time_sequence(TIMELINE, seq);
    }
}

impl Drop for RerunLogger {
    fn drop(&mut self) {
        if let Err(e) = self.flush(DROP_FLUSH_TIMEOUT) {
            eprintln!("warning: {e}");
        }
    }
}

/// Turns a viewer address into the gRPC proxy URL rerun 0.36 expects
/// (`rerun+http://HOST:PORT/proxy`). Accepts that URL itself (also `rerun+https://`,
/// `rerun://`), `http(s)://HOST:PORT[/proxy]`, `HOST:PORT` and a bare `PORT` (host 127.0.0.1).
pub fn grpc_url(addr: &str) -> anyhow::Result<String> {
    let a = addr.trim();
    ensure!(!a.is_empty(), "empty rerun viewer address");
    if a.starts_with("rerun://")
        || a.starts_with("rerun+http://")
        || a.starts_with("rerun+https://")
    {
        return Ok(a.to_string());
    }
    let (scheme, rest) = if let Some(r) = a.strip_prefix("http://") {
        ("rerun+http", r)
    } else if let Some(r) = a.strip_prefix("https://") {
        ("rerun+https", r)
    } else if a.contains("://") {
        bail!(
            "rerun viewer address {addr:?}: unsupported scheme (use HOST:PORT or rerun+http://HOST:PORT/proxy)"
        );
    } else {
        ("rerun+http", a)
    };
    let host_port = rest.trim_end_matches('/');
    let host_port = host_port.strip_suffix("/proxy").unwrap_or(host_port);
    ensure!(
        !host_port.is_empty() && !host_port.contains('/'),
        "rerun viewer address {addr:?}: expected HOST:PORT"
    );
    let host_port = if host_port.chars().all(|c| c.is_ascii_digit()) {
        format!("127.0.0.1:{host_port}")
    } else {
        host_port.to_string()
    };
    let port = host_port
        .rsplit_once(':')
        .map(|(_, p)| p)
        .with_context(|| format!("rerun viewer address {addr:?}: no port (expected HOST:PORT)"))?;
    port.parse::<u16>()
        .with_context(|| format!("rerun viewer address {addr:?}: bad port {port:?}"))?;
    Ok(format!("{scheme}://{host_port}/proxy"))
}

/// Entity path of the keyframe frustum of frame `frame`.
fn keyframe_path(frame: usize) -> String {
    format!("world/object/keyframes/kf_{frame:06}")
}

fn check_size(
    what: &str,
    got: (usize, usize),
    want: (usize, usize),
    stem: &str,
) -> anyhow::Result<()> {
    ensure!(
        got == want,
        "frame {stem}: {what} is {}x{} but the camera is {}x{}",
        got.0,
        got.1,
        want.0,
        want.1
    );
    Ok(())
}

/// The rerun pinhole of `camera` (OpenCV axes, which is rerun's default `RDF`).
fn pinhole(camera: &PinholeCamera) -> rerun::Pinhole {
    rerun::Pinhole::from_focal_length_and_resolution(
        [camera.fx as f32, camera.fy as f32],
        [camera.width as f32, camera.height as f32],
    )
    .with_principal_point([camera.cx as f32, camera.cy as f32])
}

/// A rerun transform (child -> parent) from an `Se3` mapping the child frame to the parent frame.
fn transform(t: &Se3) -> rerun::Transform3D {
    let q = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix(&t.rotation));
    let c = q.coords; // [i, j, k, w]
    rerun::Transform3D::from_translation_rotation(
        [
            t.translation.x as f32,
            t.translation.y as f32,
            t.translation.z as f32,
        ],
        rerun::Quaternion::from_xyzw([c.x as f32, c.y as f32, c.z as f32, c.w as f32]),
    )
}

fn dims(width: usize, height: usize) -> [u32; 2] {
    // Image sizes are far below u32::MAX; saturate rather than wrap if ever not.
    [
        u32::try_from(width).unwrap_or(u32::MAX),
        u32::try_from(height).unwrap_or(u32::MAX),
    ]
}

fn rgb_image(rgb: &Image<[u8; 3]>) -> rerun::Image {
    let bytes: Vec<u8> = rgb.as_slice().iter().flatten().copied().collect();
    rerun::Image::from_rgb24(bytes, dims(rgb.width(), rgb.height()))
}

fn depth_image(depth: &Image<f32>) -> rerun::DepthImage {
    let bytes: Vec<u8> = depth
        .as_slice()
        .iter()
        .flat_map(|&d| {
            let d = if d.is_finite() && d > 0.0 { d } else { 0.0 };
            d.to_le_bytes()
        })
        .collect();
    rerun::DepthImage::from_data_type_and_bytes(
        bytes,
        dims(depth.width(), depth.height()),
        rerun::ChannelDatatype::F32,
    )
    .with_meter(1.0)
}

fn mask_image(mask: &Image<bool>) -> rerun::SegmentationImage {
    let bytes: Vec<u8> = mask.as_slice().iter().map(|&m| u8::from(m)).collect();
    rerun::SegmentationImage::new(
        bytes,
        rerun::ImageFormat::segmentation(
            dims(mask.width(), mask.height()),
            rerun::ChannelDatatype::U8,
        ),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn grpc_url_forms() {
        let want = "rerun+http://127.0.0.1:9876/proxy";
        for a in [
            "127.0.0.1:9876",
            "9876",
            "http://127.0.0.1:9876",
            "http://127.0.0.1:9876/proxy",
            "rerun+http://127.0.0.1:9876/proxy",
            " 127.0.0.1:9876/ ",
        ] {
            assert_eq!(grpc_url(a).unwrap(), want, "{a}");
        }
        assert_eq!(
            grpc_url("viewer.local:1234").unwrap(),
            "rerun+http://viewer.local:1234/proxy"
        );
        assert_eq!(
            grpc_url("https://h:443").unwrap(),
            "rerun+https://h:443/proxy"
        );
        for bad in ["", "localhost", "h:port", "h:99999", "ftp://h:1", "h:1/x/y"] {
            assert!(grpc_url(bad).is_err(), "{bad:?} accepted");
        }
    }

    #[test]
    fn transform_round_trips_the_rotation() {
        let xi = sixdope_geom::Vec6::new(0.1, -0.2, 0.5, 0.3, -1.1, 2.0);
        let t = Se3::exp(&xi);
        let q = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix(&t.rotation));
        let back = q.to_rotation_matrix().into_inner();
        assert!((back - t.rotation).norm() < 1e-9);
    }

    fn synthetic() -> (PinholeCamera, Image<[u8; 3]>, Image<f32>, Image<bool>) {
        let cam = PinholeCamera::new(100.0, 100.0, 31.5, 23.5, 64, 48).unwrap();
        let rgb = Image::from_fn(64, 48, |x, y| [x as u8 * 4, y as u8 * 5, 128]);
        let depth = Image::from_fn(64, 48, |x, _| if x == 0 { f32::NAN } else { 0.6 });
        let mask = Image::from_fn(64, 48, |x, y| {
            (20..40).contains(&x) && (10..30).contains(&y)
        });
        (cam, rgb, depth, mask)
    }

    #[test]
    fn writes_a_non_empty_rrd_and_rejects_bad_sizes() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("t.rrd");
        let (cam, rgb, depth, mask) = synthetic();
        {
            let log = RerunLogger::to_file(&path).unwrap();
            let pose = ObjectInCamera::from_se3(Se3::from_translation(Vec3::new(0.0, 0.0, 0.6)));
            for i in 0..3 {
                log.log_frame(
                    i,
                    &format!("{i:06}"),
                    &cam,
                    &rgb,
                    &depth,
                    Some(&mask),
                    Some(&pose),
                    "ok",
                    12.5,
                )
                .unwrap();
                log.log_keyframes(i, &[(0, pose.inverse())], &cam).unwrap();
                log.log_points(
                    i,
                    "model",
                    &[Vec3::zeros(), Vec3::x()],
                    Some(&[[255, 0, 0]; 2]),
                )
                .unwrap();
                log.log_render(i, &rgb).unwrap();
            }
            let small = Image::filled(10, 10, 0.5f32);
            let err = log
                .log_frame(3, "000003", &cam, &rgb, &small, None, None, "", 0.0)
                .unwrap_err();
            assert!(err.to_string().contains("depth image is 10x10"), "{err}");
            assert!(log.log_points(3, "", &[], None).is_err());
            assert!(log.log_points(3, "p", &[Vec3::zeros()], Some(&[])).is_err());
            log.flush(Duration::from_secs(10)).unwrap();
        }
        let empty_path = dir.path().join("empty.rrd");
        drop(RerunLogger::to_file(&empty_path).unwrap());
        let bytes = std::fs::read(&path).unwrap();
        let empty = std::fs::read(&empty_path).unwrap();
        assert_eq!(&bytes[..4], b"RRF2", "not an rrd file");
        assert_eq!(&empty[..4], b"RRF2", "not an rrd file");
        // The frames (compressed on disk) must add real payload over the static-only recording.
        assert!(
            bytes.len() > empty.len() + 2000,
            "rrd with frames {} B vs empty {} B",
            bytes.len(),
            empty.len()
        );
    }

    #[test]
    fn to_file_names_the_bad_path() {
        let err = match RerunLogger::to_file(Path::new("/nonexistent-dir/x/run.rrd")) {
            Ok(_) => panic!("opened a file in a missing directory"),
            Err(e) => format!("{e:#}"),
        };
        assert!(err.contains("/nonexistent-dir/x/run.rrd"), "{err}");
    }
}
