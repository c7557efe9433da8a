//! Sequence configuration, in-process frame synthesis ([`Synthesizer`], and [`SynthSequence`]
//! which is a [`sixdope_io::Sequence`]), and [`generate()`], which writes a sequence in the
//! YCBInEOAT layout with its ground truth:
//!
//! ```text
//! OUT/rgb/000000.png          8-bit RGB
//! OUT/depth/000000.png        16-bit depth, millimetres, 0 = no reading
//! OUT/masks/000000.png        visible object mask, 0 / 255
//! OUT/annotated_poses/000000.txt   T_cam_obj, 4x4, metres
//! OUT/cam_K.txt               3x3 intrinsics
//! OUT/model.ply               ground-truth mesh, object frame, metres (binary PLY)
//! OUT/points.xyz              surface samples, object frame, metres (for ADD / ADD-S)
//! OUT/meta.json               every parameter, the seed, the camera and the scene layout
//! ```
//!
//! The same configuration (seed included) gives the same bytes.

use std::path::{Path, PathBuf};
use std::str::FromStr;
use std::time::Instant;

use sixdope_geom::{Image, ObjectInCamera, PinholeCamera, Vec3};
use sixdope_io::IoError;
use sixdope_io::image_io::{write_depth_png_mm, write_mask_png, write_rgb_png};

use crate::SynthError;
use crate::object::{Builtin, SynthObject};
use crate::raster::RenderOutput;
use crate::scene::{ID_OBJECT, MotionProfile, Scene, SceneParams, view_coverage};
use crate::sensor::{NoiseLevel, SensorModel, apply};

/// Which object to render.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum ModelSpec {
    /// A built-in procedural object.
    Builtin(Builtin),
    /// A textured OBJ file (with its MTL and texture image).
    Path(PathBuf),
}

impl FromStr for ModelSpec {
    type Err = String;
    /// `builtin:box`, `builtin:can`, or a path to an OBJ file.
    fn from_str(s: &str) -> Result<Self, String> {
        match s.strip_prefix("builtin:") {
            Some("box") => Ok(Self::Builtin(Builtin::Box)),
            Some("can") => Ok(Self::Builtin(Builtin::Can)),
            Some(other) => Err(format!(
                "unknown built-in model `builtin:{other}` (expected builtin:box or builtin:can)"
            )),
            None if s.trim().is_empty() => Err("empty model path".into()),
            None => Ok(Self::Path(PathBuf::from(s))),
        }
    }
}

impl std::fmt::Display for ModelSpec {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Builtin(Builtin::Box) => f.write_str("builtin:box"),
            Self::Builtin(Builtin::Can) => f.write_str("builtin:can"),
            Self::Path(p) => write!(f, "{}", p.display()),
        }
    }
}

impl serde::Serialize for ModelSpec {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_str(&self.to_string())
    }
}

impl<'de> serde::Deserialize<'de> for ModelSpec {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        let s = String::deserialize(d)?;
        s.parse().map_err(serde::de::Error::custom)
    }
}

/// Everything that decides a synthetic sequence. `Default` is a 300-frame `builtin:box`
/// sequence at 2 degrees per frame with RealSense-like noise, 640x480.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct SynthConfig {
    /// The object.
    pub model: ModelSpec,
    /// Number of frames (at least 1).
    pub frames: usize,
    /// Seed of the motion, occluders and noise.
    pub seed: u64,
    /// Nominal rotation speed, degrees per frame (>= 0).
    pub speed_deg: f64,
    /// Number of hand-like occluders that cross the object.
    pub occluders: usize,
    /// Sensor noise.
    pub noise: NoiseLevel,
    /// Image width, pixels.
    pub width: usize,
    /// Image height, pixels.
    pub height: usize,
    /// Speed profile.
    pub motion: MotionProfile,
    /// Frames `[a, b)` during which an occluder hides the object completely (its visible mask is
    /// empty); it slides in over the 6 frames before `a` and out over the 6 frames from `b`.
    pub full_occlusion: Option<(usize, usize)>,
    /// Motion blur: colour is the mean of this many renders spread over the inter-frame interval
    /// (1 = no blur). Depth and masks are never blurred.
    pub blur_samples: usize,
    /// Render an OBJ without texture in plain grey instead of failing when its texture is missing.
    pub untextured: bool,
    /// Number of surface samples written to `points.xyz`.
    pub points: usize,
    /// Camera-to-object distance, metres.
    pub distance: f64,
}

impl Default for SynthConfig {
    fn default() -> Self {
        Self {
            model: ModelSpec::Builtin(Builtin::Box),
            frames: 300,
            seed: 0,
            speed_deg: 2.0,
            occluders: 0,
            noise: NoiseLevel::Realsense,
            width: 640,
            height: 480,
            motion: MotionProfile::Constant,
            full_occlusion: None,
            blur_samples: 1,
            untextured: false,
            points: 2000,
            distance: 0.65,
        }
    }
}

impl SynthConfig {
    /// Checks every parameter's range, naming the one at fault.
    pub fn validate(&self) -> Result<(), SynthError> {
        let bad = |m: String| Err(SynthError::Config(m));
        if self.frames == 0 {
            return bad("frames must be at least 1".into());
        }
        if !(self.speed_deg.is_finite() && self.speed_deg >= 0.0) {
            return bad(format!(
                "speed must be a finite number of degrees per frame >= 0, got {}",
                self.speed_deg
            ));
        }
        if self.speed_deg > 90.0 {
            return bad(format!(
                "speed {} deg/frame is above the 90 allowed",
                self.speed_deg
            ));
        }
        if !(16..=8192).contains(&self.width) || !(16..=8192).contains(&self.height) {
            return bad(format!(
                "image size {}x{} is outside 16..=8192",
                self.width, self.height
            ));
        }
        if self.occluders > 32 {
            return bad(format!("at most 32 occluders, got {}", self.occluders));
        }
        if let Some((a, b)) = self.full_occlusion
            && !(a < b && b <= self.frames)
        {
            return bad(format!(
                "full-occlusion window [{a}, {b}) must satisfy a < b <= frames ({})",
                self.frames
            ));
        }
        if !(1..=64).contains(&self.blur_samples) {
            return bad(format!(
                "blur samples must be in 1..=64, got {}",
                self.blur_samples
            ));
        }
        if !(1..=10_000_000).contains(&self.points) {
            return bad(format!(
                "points must be in 1..=10000000, got {}",
                self.points
            ));
        }
        if !(self.distance.is_finite() && (0.2..=5.0).contains(&self.distance)) {
            return bad(format!(
                "distance must be in 0.2..=5 m, got {}",
                self.distance
            ));
        }
        Ok(())
    }

    /// Loads (or builds) the configured object.
    pub fn load_object(&self) -> Result<SynthObject, SynthError> {
        match &self.model {
            ModelSpec::Builtin(b) => Ok(SynthObject::builtin(*b)),
            ModelSpec::Path(p) => SynthObject::load_obj(p, self.untextured),
        }
    }
}

/// One synthesized frame.
#[derive(Debug, Clone)]
pub struct SynthFrame {
    /// Frame index.
    pub index: usize,
    /// File stem (`000042`).
    pub stem: String,
    /// Colour after the sensor model.
    pub rgb: Image<[u8; 3]>,
    /// Sensor depth, metres, 0 = no reading (whole millimetres unless the noise is `none`).
    pub depth: Image<f32>,
    /// Visible object mask (exact, from the render).
    pub mask: Image<bool>,
    /// Ground-truth pose.
    pub pose: ObjectInCamera,
    /// Surface id per pixel (see [`crate::scene`]'s `ID_*` constants).
    pub ids: Image<u8>,
}

/// A prepared sequence: the scene and motion are built once; any frame renders on demand.
#[derive(Debug, Clone)]
pub struct Synthesizer {
    config: SynthConfig,
    scene: Scene,
    sensor: SensorModel,
}

/// File stem of frame `i`: six zero-padded digits.
pub fn stem(i: usize) -> String {
    format!("{i:06}")
}

impl Synthesizer {
    /// Validates the configuration, loads the object and builds the scene and motion.
    pub fn new(config: &SynthConfig) -> Result<Self, SynthError> {
        config.validate()?;
        let object = config.load_object()?;
        if config.distance < object.radius + 0.15 {
            return Err(SynthError::Config(format!(
                "distance {} m is too close for an object of radius {:.3} m",
                config.distance, object.radius
            )));
        }
        let scene = Scene::new(
            object,
            &SceneParams {
                width: config.width,
                height: config.height,
                frames: config.frames,
                seed: config.seed,
                speed_deg: config.speed_deg,
                motion: config.motion,
                occluders: config.occluders,
                full_occlusion: config.full_occlusion,
                distance: config.distance,
            },
        );
        Ok(Self {
            config: config.clone(),
            scene,
            sensor: SensorModel::for_level(config.noise),
        })
    }

    /// The configuration.
    pub fn config(&self) -> &SynthConfig {
        &self.config
    }

    /// The scene (camera, table, wall, object, occluders, motion).
    pub fn scene(&self) -> &Scene {
        &self.scene
    }

    /// The sensor model in use.
    pub fn sensor(&self) -> &SensorModel {
        &self.sensor
    }

    /// The camera.
    pub fn camera(&self) -> PinholeCamera {
        self.scene.camera
    }

    /// Number of frames.
    pub fn len(&self) -> usize {
        self.scene.len()
    }

    /// `true` when there are no frames (never, for a validated configuration).
    pub fn is_empty(&self) -> bool {
        self.scene.is_empty()
    }

    /// The object.
    pub fn object(&self) -> &SynthObject {
        &self.scene.object
    }

    /// Ground-truth pose of frame `i` (`None` past the end).
    pub fn pose(&self, i: usize) -> Option<ObjectInCamera> {
        self.scene
            .poses
            .get(i)
            .map(|t| ObjectInCamera::from_se3(*t))
    }

    /// The ground-truth mesh in the object frame (metres).
    pub fn model_mesh(&self) -> sixdope_geom::TriMesh {
        self.scene.object.mesh.trimesh()
    }

    /// `config.points` surface samples of the model, object frame (deterministic for the seed).
    pub fn model_points(&self) -> Vec<Vec3> {
        self.model_mesh()
            .sample_surface(self.config.points, self.config.seed)
            .map(|v| v.into_iter().map(|(p, _)| p).collect())
            .unwrap_or_default()
    }

    /// Fraction of the view sphere the sequence shows (views within 25 degrees).
    pub fn view_coverage(&self) -> f64 {
        view_coverage(&self.scene.poses, &self.scene.object.centre, 25.0)
    }

    /// The clean render of frame `i` (no sensor model, no blur).
    pub fn render_clean(&self, i: usize) -> RenderOutput {
        let i = i.min(self.len().saturating_sub(1));
        self.scene.render(i, 1.0)
    }

    /// Renders frame `i` with blur and sensor noise (`i` is clamped to the last frame).
    pub fn frame(&self, i: usize) -> SynthFrame {
        let i = i.min(self.len().saturating_sub(1));
        let mut clean = self.render_clean(i);
        let b = self.config.blur_samples;
        if b > 1 && i > 0 {
            let mut acc: Vec<[f32; 3]> = clean.color.as_slice().to_vec();
            for j in 1..b {
                let s = j as f64 / b as f64;
                let r = self.scene.render(i, s);
                for (a, c) in acc.iter_mut().zip(r.color.as_slice()) {
                    for k in 0..3 {
                        a[k] += c[k];
                    }
                }
            }
            for a in acc.iter_mut() {
                for v in a.iter_mut() {
                    *v /= b as f32;
                }
            }
            let (w, h) = clean.color.size();
            clean.color = Image::from_vec(w, h, acc).expect("same size as the render");
        }
        let (rgb, depth) = apply(
            &self.sensor,
            &self.scene.camera,
            &clean,
            self.config.seed,
            i as u64,
        );
        SynthFrame {
            index: i,
            stem: stem(i),
            rgb,
            depth,
            mask: clean.mask(ID_OBJECT),
            pose: ObjectInCamera::from_se3(self.scene.poses[i]),
            ids: clean.ids,
        }
    }
}

/// A synthetic sequence rendered on demand, usable wherever a [`sixdope_io::Sequence`] is
/// (the tracker and `sixdope demo` run on it with no files). Its frames equal what
/// [`generate()`] writes, except that depth is not rounded to millimetres for noise `none`.
#[derive(Debug, Clone)]
pub struct SynthSequence {
    synth: Synthesizer,
    stems: Vec<String>,
}

impl SynthSequence {
    /// Prepares the sequence of a configuration.
    pub fn new(config: &SynthConfig) -> Result<Self, SynthError> {
        let synth = Synthesizer::new(config)?;
        let stems = (0..synth.len()).map(stem).collect();
        Ok(Self { synth, stems })
    }

    /// The underlying synthesizer (ground truth, model, scene).
    pub fn synthesizer(&self) -> &Synthesizer {
        &self.synth
    }
}

impl sixdope_io::Sequence for SynthSequence {
    fn name(&self) -> String {
        format!(
            "synth:{}:seed{}",
            self.synth.config.model, self.synth.config.seed
        )
    }
    fn len(&self) -> usize {
        self.synth.len()
    }
    fn stem(&self, i: usize) -> Option<&str> {
        self.stems.get(i).map(|s| s.as_str())
    }
    fn camera(&self) -> PinholeCamera {
        self.synth.camera()
    }
    fn frame(&self, i: usize) -> Result<sixdope_io::Frame, IoError> {
        if i >= self.synth.len() {
            return Err(IoError::Invalid(format!(
                "frame {i} is past the end of a {}-frame synthetic sequence",
                self.synth.len()
            )));
        }
        let f = self.synth.frame(i);
        Ok(sixdope_io::Frame {
            index: i,
            stem: f.stem,
            rgb: f.rgb,
            depth: f.depth,
            mask: Some(f.mask),
            camera: self.synth.camera(),
            gt_pose: Some(f.pose),
        })
    }
}

/// What [`generate()`] did.
#[derive(Debug, Clone)]
pub struct SynthSummary {
    /// The sequence folder.
    pub out_dir: PathBuf,
    /// Frames written.
    pub frames: usize,
    /// The camera.
    pub camera: PinholeCamera,
    /// Wall-clock time of the whole run, seconds.
    pub seconds: f64,
    /// Fraction of the view sphere shown (views within 25 degrees).
    pub view_coverage: f64,
    /// Warnings for the user (e.g. an OBJ rendered untextured).
    pub warnings: Vec<String>,
}

const FRAME_DIRS: [&str; 4] = ["rgb", "depth", "masks", "annotated_poses"];

/// Writes the sequence of `config` into `out_dir` (created if needed), calling
/// `progress(done, total)` after each frame is on disk. Frames are written as they are rendered
/// (rendering of frame `i + 1` overlaps writing frame `i`). Refuses a folder that already holds
/// frames, so that sequences of different runs never mix.
pub fn generate(
    config: &SynthConfig,
    out_dir: &Path,
    progress: &mut dyn FnMut(usize, usize),
) -> Result<SynthSummary, SynthError> {
    let t0 = Instant::now();
    let synth = Synthesizer::new(config)?;
    for d in FRAME_DIRS {
        let p = out_dir.join(d);
        if p.is_dir()
            && std::fs::read_dir(&p)
                .map_err(|e| IoError::os(&p, e))?
                .next()
                .is_some()
        {
            return Err(SynthError::Config(format!(
                "{} already holds files; write to an empty folder (or remove it first)",
                p.display()
            )));
        }
    }
    for d in FRAME_DIRS {
        let p = out_dir.join(d);
        std::fs::create_dir_all(&p).map_err(|e| IoError::os(&p, e))?;
    }
    let coverage = synth.view_coverage();
    write_meta(&synth, &out_dir.join("meta.json"), coverage)?;
    sixdope_io::image_io::write_cam_k(&out_dir.join("cam_K.txt"), &synth.camera())?;
    sixdope_io::mesh::ply::write_ply(&out_dir.join("model.ply"), &synth.model_mesh())?;
    write_xyz(&out_dir.join("points.xyz"), &synth.model_points())?;
    let n = synth.len();
    let mut pending: Option<SynthFrame> = None;
    for i in 0..=n {
        let (next, written) = rayon::join(
            || (i < n).then(|| synth.frame(i)),
            || match pending.take() {
                Some(f) => write_frame(out_dir, &f).map(|_| true),
                None => Ok(false),
            },
        );
        if written? {
            progress(i, n);
        }
        pending = next;
    }
    Ok(SynthSummary {
        out_dir: out_dir.to_path_buf(),
        frames: n,
        camera: synth.camera(),
        seconds: t0.elapsed().as_secs_f64(),
        view_coverage: coverage,
        warnings: synth.object().warnings.clone(),
    })
}

fn write_frame(dir: &Path, f: &SynthFrame) -> Result<(), SynthError> {
    let (a, b) = rayon::join(
        || write_rgb_png(&dir.join("rgb").join(format!("{}.png", f.stem)), &f.rgb),
        || -> Result<(), IoError> {
            write_depth_png_mm(&dir.join("depth").join(format!("{}.png", f.stem)), &f.depth)?;
            write_mask_png(&dir.join("masks").join(format!("{}.png", f.stem)), &f.mask)?;
            write_pose_fast(
                &dir.join("annotated_poses").join(format!("{}.txt", f.stem)),
                &f.pose,
            )?;
            Ok(())
        },
    );
    a?;
    Ok(b?)
}

/// Writes a pose file in exactly the format of `sixdope_io::pose::write_pose` (4 rows of 4,
/// `{:.18e}`), without its per-file `fsync`, which made writing 4x slower than rendering.
fn write_pose_fast(path: &Path, pose: &ObjectInCamera) -> Result<(), IoError> {
    let m = pose.to_matrix();
    let mut text = String::new();
    for r in 0..4 {
        let row: Vec<String> = (0..4).map(|c| format!("{:.18e}", m[(r, c)])).collect();
        text.push_str(&row.join(" "));
        text.push('\n');
    }
    std::fs::write(path, text).map_err(|e| IoError::os(path, e))
}

fn write_text(path: &Path, text: &str) -> Result<(), SynthError> {
    std::fs::write(path, text).map_err(|e| IoError::os(path, e).into())
}

/// Writes `points.xyz`: one `x y z` line per point, metres.
pub fn write_xyz(path: &Path, pts: &[Vec3]) -> Result<(), SynthError> {
    let mut s = String::with_capacity(pts.len() * 30);
    for p in pts {
        s.push_str(&format!("{:.6} {:.6} {:.6}\n", p.x, p.y, p.z));
    }
    write_text(path, &s)
}

fn write_meta(synth: &Synthesizer, path: &Path, coverage: f64) -> Result<(), SynthError> {
    let cam = synth.camera();
    let obj = synth.object();
    let (lo, hi) = obj.mesh.bounds().unwrap_or((Vec3::zeros(), Vec3::zeros()));
    let sc = synth.scene();
    let occ: Vec<serde_json::Value> = sc
        .occluders
        .iter()
        .enumerate()
        .map(|(k, o)| {
            serde_json::json!({
                "id": crate::scene::ID_OCCLUDER as usize + k,
                "frames": [o.window.0, o.window.1],
                "full": o.full,
            })
        })
        .collect();
    let m = sc.t_cam_world.to_matrix();
    let t_cam_world: Vec<Vec<f64>> = (0..4)
        .map(|r| (0..4).map(|c| m[(r, c)]).collect())
        .collect();
    let meta = serde_json::json!({
        "generator": format!("sixdope-synth {}", env!("CARGO_PKG_VERSION")),
        "layout": "ycbineoat",
        "config": synth.config(),
        "frames": synth.len(),
        "stems": { "first": stem(0), "last": stem(synth.len().saturating_sub(1)), "digits": 6 },
        "camera": { "fx": cam.fx, "fy": cam.fy, "cx": cam.cx, "cy": cam.cy, "width": cam.width, "height": cam.height },
        "depth_png": "uint16 millimetres, 0 = no reading",
        "poses": "annotated_poses/<stem>.txt: T_cam_obj, 4x4, metres, OpenCV camera",
        "object": {
            "name": obj.name,
            "vertices": obj.mesh.positions.len(),
            "faces": obj.mesh.faces.len(),
            "bounds_min": [lo.x, lo.y, lo.z],
            "bounds_max": [hi.x, hi.y, hi.z],
            "centre": [obj.centre.x, obj.centre.y, obj.centre.z],
            "radius": obj.radius,
            "texture": obj.mesh.texture.size(),
        },
        "sensor": synth.sensor(),
        "scene": {
            "t_cam_world": t_cam_world,
            "world": "origin on the table top under the object, y up, z towards the camera",
            "ids": { "none": 0, "object": ID_OBJECT, "table": crate::scene::ID_TABLE, "wall": crate::scene::ID_WALL },
            "occluders": occ,
        },
        "view_coverage_25deg": coverage,
        "warnings": obj.warnings,
    });
    let text = serde_json::to_string_pretty(&meta)
        .map_err(|e| SynthError::Config(format!("cannot serialize meta.json: {e}")))?;
    write_text(path, &(text + "\n"))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn model_spec_parses_and_round_trips() {
        assert_eq!(
            "builtin:can".parse::<ModelSpec>().unwrap(),
            ModelSpec::Builtin(Builtin::Can)
        );
        assert!(
            "builtin:cat"
                .parse::<ModelSpec>()
                .unwrap_err()
                .contains("builtin:box")
        );
        let p: ModelSpec = "/x/y.obj".parse().unwrap();
        assert_eq!(p.to_string(), "/x/y.obj");
        let c = SynthConfig {
            full_occlusion: Some((3, 9)),
            ..Default::default()
        };
        let j = serde_json::to_string(&c).unwrap();
        assert_eq!(serde_json::from_str::<SynthConfig>(&j).unwrap(), c);
    }

    #[test]
    fn config_validation_names_the_parameter() {
        let ok = SynthConfig::default();
        assert!(ok.validate().is_ok());
        let cases = [
            (
                SynthConfig {
                    frames: 0,
                    ..ok.clone()
                },
                "frames",
            ),
            (
                SynthConfig {
                    speed_deg: -1.0,
                    ..ok.clone()
                },
                "speed",
            ),
            (
                SynthConfig {
                    speed_deg: f64::NAN,
                    ..ok.clone()
                },
                "speed",
            ),
            (
                SynthConfig {
                    width: 0,
                    ..ok.clone()
                },
                "image size",
            ),
            (
                SynthConfig {
                    full_occlusion: Some((5, 5)),
                    ..ok.clone()
                },
                "full-occlusion",
            ),
            (
                SynthConfig {
                    full_occlusion: Some((5, 400)),
                    ..ok.clone()
                },
                "full-occlusion",
            ),
            (
                SynthConfig {
                    blur_samples: 0,
                    ..ok.clone()
                },
                "blur",
            ),
        ];
        for (c, what) in cases {
            let e = c.validate().unwrap_err().to_string();
            assert!(e.contains(what), "{e}");
        }
    }
}
