//! The scene of a synthetic sequence: a static pinhole camera looking down at a textured table
//! with a wall behind it, the object moving in front of the camera (its rotation sweeping the view
//! sphere, plus some translation) and optional hand-like occluders crossing it.
//!
//! Frames: the world frame `W` has its origin on the table top under the object's mean position,
//! `y` up and `z` towards the camera; everything the renderer draws is placed with `T_cam_*`.

use std::sync::Arc;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use sixdope_geom::{Mat3, PinholeCamera, Se3, Vec3, so3};

use crate::object::{RenderMesh, SynthObject, texture_from};
use crate::raster::{Light, RenderItem, RenderOutput, render};
use crate::texture::{skin_texture, table_texture, wall_texture};

/// Surface id of the object in [`crate::RenderOutput::ids`].
pub const ID_OBJECT: u8 = 1;
/// Surface id of the table.
pub const ID_TABLE: u8 = 2;
/// Surface id of the wall.
pub const ID_WALL: u8 = 3;
/// Surface id of the first occluder (occluder `i` has `ID_OCCLUDER + i`).
pub const ID_OCCLUDER: u8 = 4;

/// How the rotation speed varies over the sequence.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum MotionProfile {
    /// The same speed in every frame.
    #[default]
    Constant,
    /// Runs of normal motion broken by pauses (no motion for 8-15 frames) each followed by a jerk
    /// (4x the speed for 3-5 frames): the case that breaks constant-velocity trackers.
    PauseJerk,
    /// Spin about the object's own model `z` axis (the symmetry axis of YCB cans and bottles) at
    /// the nominal speed, that axis kept near world-up with a slow tilt (up to 30 degrees towards
    /// or away from the camera, so the top comes into view and goes out of it) and a slow roll
    /// (up to 15 degrees in the image plane): the case where geometry alone cannot see the
    /// rotation and only texture can.
    Spin,
}

impl std::str::FromStr for MotionProfile {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s.to_ascii_lowercase().replace('_', "-").as_str() {
            "constant" => Ok(Self::Constant),
            "pause-jerk" | "pausejerk" => Ok(Self::PauseJerk),
            "spin" => Ok(Self::Spin),
            o => Err(format!(
                "unknown motion profile `{o}` (expected constant, pause-jerk or spin)"
            )),
        }
    }
}

impl std::fmt::Display for MotionProfile {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Self::Constant => "constant",
            Self::PauseJerk => "pause-jerk",
            Self::Spin => "spin",
        })
    }
}

/// Per-frame speed factors of a profile (1 = the nominal speed).
pub fn speed_factors(profile: MotionProfile, frames: usize, rng: &mut ChaCha8Rng) -> Vec<f64> {
    match profile {
        MotionProfile::Constant | MotionProfile::Spin => vec![1.0; frames],
        MotionProfile::PauseJerk => {
            let mut f = Vec::with_capacity(frames);
            while f.len() < frames {
                let run = rng.random_range(15..30);
                f.extend(std::iter::repeat_n(1.0, run));
                let pause = rng.random_range(8..16);
                f.extend(std::iter::repeat_n(0.0, pause));
                let jerk = rng.random_range(3..6);
                f.extend(std::iter::repeat_n(4.0, jerk));
            }
            f.truncate(frames);
            f
        }
    }
}

/// An occluder mesh and where it is in each frame.
#[derive(Debug, Clone)]
pub struct Occluder {
    /// Geometry in the occluder's own frame.
    pub mesh: RenderMesh,
    /// `T_cam_occluder` per frame; `None` where it is out of the scene.
    pub poses: Vec<Option<Se3>>,
    /// Frames `[start, end)` during which it moves across the object.
    pub window: (usize, usize),
    /// `true` for the occluder of the full-occlusion window.
    pub full: bool,
}

/// Everything needed to render any frame of a sequence.
#[derive(Debug, Clone)]
pub struct Scene {
    /// The static camera.
    pub camera: PinholeCamera,
    /// `T_cam_world`.
    pub t_cam_world: Se3,
    /// Table top (world frame).
    pub table: RenderMesh,
    /// Wall behind the object (world frame).
    pub wall: RenderMesh,
    /// The object.
    pub object: SynthObject,
    /// Ground truth `T_cam_obj` per frame.
    pub poses: Vec<Se3>,
    /// Occluders (partial ones first, then the full-occlusion one, if any).
    pub occluders: Vec<Occluder>,
    /// Scene lighting.
    pub light: Light,
    /// The static table and wall, rendered once.
    pub background: RenderOutput,
}

/// What decides the scene (a subset of [`crate::SynthConfig`]).
#[derive(Debug, Clone)]
pub struct SceneParams {
    /// Image width, pixels.
    pub width: usize,
    /// Image height, pixels.
    pub height: usize,
    /// Number of frames.
    pub frames: usize,
    /// Seed of the motion and occluders.
    pub seed: u64,
    /// Nominal rotation speed, degrees per frame.
    pub speed_deg: f64,
    /// Speed profile.
    pub motion: MotionProfile,
    /// Number of partial occluders.
    pub occluders: usize,
    /// Frames `[a, b)` where the object is hidden completely.
    pub full_occlusion: Option<(usize, usize)>,
    /// Camera-to-object distance, metres.
    pub distance: f64,
}

/// A uniformly random rotation (from a random unit quaternion).
fn random_rotation(rng: &mut ChaCha8Rng) -> Mat3 {
    loop {
        let q: [f64; 4] = [0, 1, 2, 3].map(|_| rng.random_range(-1.0..1.0));
        let n2: f64 = q.iter().map(|x| x * x).sum();
        if n2 > 1e-3 && n2 <= 1.0 {
            let q = nalgebra::UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(
                q[0], q[1], q[2], q[3],
            ));
            return q.to_rotation_matrix().into_inner();
        }
    }
}

/// `T_cam_world` of an OpenCV camera at `eye` looking at `target` with world `up`.
pub fn look_at(eye: Vec3, target: Vec3, up: Vec3) -> Se3 {
    let z = (target - eye).normalize();
    let x = z.cross(&up).normalize();
    let y = z.cross(&x);
    let r_world_cam = Mat3::from_columns(&[x, y, z]);
    Se3::new(r_world_cam, eye).inverse()
}

/// A copy of `mesh` moved by `t` (positions and normals).
fn moved(mesh: &RenderMesh, t: &Se3) -> RenderMesh {
    let r: nalgebra::Matrix3<f32> = t.rotation.cast();
    RenderMesh {
        positions: mesh
            .positions
            .iter()
            .map(|p| t.transform_point(p))
            .collect(),
        normals: mesh
            .normals
            .iter()
            .map(|c| c.map(|n| (r * nalgebra::Vector3::from(n)).into()))
            .collect(),
        ..mesh.clone()
    }
}

fn merge(parts: Vec<RenderMesh>) -> RenderMesh {
    let mut it = parts.into_iter();
    let mut m = it.next().expect("at least one part");
    for p in it {
        let off = m.positions.len() as u32;
        m.positions.extend(p.positions);
        m.faces.extend(p.faces.iter().map(|f| f.map(|i| i + off)));
        m.uvs.extend(p.uvs);
        m.normals.extend(p.normals);
    }
    m
}

/// A hand: a flat palm ellipsoid at the origin (palm facing -z... i.e. its flat axis is z),
/// four fingers and a thumb pointing along +y, and a forearm along -y. `scale` 1 is an adult hand.
pub fn hand_mesh(scale: f64, tex: Arc<crate::Texture>) -> RenderMesh {
    let s = scale;
    let rot_x_to_y = Se3::new(
        so3::exp(&Vec3::new(0.0, 0.0, std::f64::consts::FRAC_PI_2)),
        Vec3::zeros(),
    );
    let mut parts = vec![RenderMesh::ellipsoid(
        Vec3::new(0.045 * s, 0.05 * s, 0.016 * s),
        12,
        24,
        tex.clone(),
    )];
    for (k, len) in [0.06, 0.07, 0.065, 0.05].into_iter().enumerate() {
        let x = (-0.03 + 0.02 * k as f64) * s;
        let cap = RenderMesh::capsule(len * s, 0.0085 * s, tex.clone());
        let t = Se3::from_translation(Vec3::new(x, (0.05 + len / 2.0) * s, 0.0)) * rot_x_to_y;
        parts.push(moved(&cap, &t));
    }
    let thumb = RenderMesh::capsule(0.05 * s, 0.01 * s, tex.clone());
    let t = Se3::new(
        so3::exp(&Vec3::new(0.0, 0.0, 0.6)),
        Vec3::new(-0.055 * s, 0.015 * s, 0.0),
    );
    parts.push(moved(&thumb, &t));
    let arm = RenderMesh::capsule(0.2 * s, 0.03 * s, tex);
    let t = Se3::from_translation(Vec3::new(0.0, -0.15 * s, 0.0)) * rot_x_to_y;
    parts.push(moved(&arm, &t));
    merge(parts).detect_closed()
}

/// Directions on the unit sphere, quasi-uniform (Fibonacci lattice).
pub fn fibonacci_sphere(n: usize) -> Vec<Vec3> {
    let golden = std::f64::consts::PI * (3.0 - 5f64.sqrt());
    (0..n)
        .map(|i| {
            let z = 1.0 - 2.0 * (i as f64 + 0.5) / n as f64;
            let r = (1.0 - z * z).sqrt();
            let ph = golden * i as f64;
            Vec3::new(r * ph.cos(), r * ph.sin(), z)
        })
        .collect()
}

/// Fraction of view directions (200 quasi-uniform ones, in the object frame) that lie within
/// `within_deg` of some frame's direction from the object centre to the camera: how much of the
/// view sphere a sequence shows.
pub fn view_coverage(poses: &[Se3], centre: &Vec3, within_deg: f64) -> f64 {
    let views: Vec<Vec3> = poses
        .iter()
        .map(|t| {
            let inv = t.inverse();
            (inv.transform_point(&Vec3::zeros()) - centre).normalize()
        })
        .collect();
    let c = within_deg.to_radians().cos();
    let dirs = fibonacci_sphere(200);
    let hit = dirs
        .iter()
        .filter(|d| views.iter().any(|v| v.dot(d) >= c))
        .count();
    hit as f64 / dirs.len() as f64
}

impl Scene {
    /// Builds the scene and the whole motion for `object` (deterministic for the seed).
    pub fn new(object: SynthObject, p: &SceneParams) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(crate::rng::hash3(p.seed, 0x0005_CE4E, 0));
        let scale = p.width as f64 / 640.0;
        let camera = PinholeCamera {
            fx: 600.0 * scale,
            fy: 600.0 * scale,
            cx: (p.width as f64 - 1.0) / 2.0,
            cy: (p.height as f64 - 1.0) / 2.0,
            width: p.width,
            height: p.height,
        };
        let r = object.radius;
        // Translation amplitudes (world x, y, z), metres.
        let amp = Vec3::new(0.05, 0.03, 0.06);
        let centre_w = Vec3::new(0.0, r + amp.y + 0.02, 0.0);
        let elev = 25f64.to_radians();
        let eye = centre_w + Vec3::new(0.0, elev.sin(), elev.cos()) * p.distance;
        let t_cam_world = look_at(eye, centre_w, Vec3::y());
        // Table and wall.
        let wall_z = -(r + amp.z + 0.3);
        let table_tex = texture_from(table_texture(512, 0x7AB1E));
        let wall_tex = texture_from(wall_texture(1024, 0x3A11));
        let (x0, x1, z1) = (-2.0, 2.0, eye.z + 0.5);
        let table = RenderMesh::grid(24, 24, table_tex, |s, t| {
            let (x, z) = (x0 + (x1 - x0) * s, wall_z + (z1 - wall_z) * t);
            (
                Vec3::new(x, 0.0, z),
                Vec3::y(),
                [(x / 0.6) as f32, (z / 0.6) as f32],
            )
        });
        let wall = RenderMesh::grid(24, 12, wall_tex, |s, t| {
            let (x, y) = (x0 + (x1 - x0) * s, 2.0 * t);
            (
                Vec3::new(x, y, wall_z),
                Vec3::z(),
                [(x / 1.5) as f32, (y / 1.5) as f32],
            )
        });
        // Rotation: the view direction (object centre -> camera, in the object frame) follows a
        // spherical spiral from a random pole to its antipode and back, turns 45 degrees apart,
        // so that ~1000 degrees of rotation show every side within ~25 degrees. Each frame
        // rotates by exactly `speed * factor` about an axis tilted 20 degrees out of the image
        // plane (a tumble plus some roll about the line of sight).
        let factors = speed_factors(p.motion, p.frames, &mut rng);
        let step = p.speed_deg.to_radians();
        let mut rot = random_rotation(&mut rng);
        let phases: [f64; 3] = [0, 1, 2].map(|_| rng.random_range(0.0..std::f64::consts::TAU));
        let v_cam = -t_cam_world.transform_point(&centre_w).normalize();
        let e3 = rot.transpose() * v_cam;
        let e1 = e3.cross(&Vec3::new(0.3, 0.9, 0.3)).normalize();
        let e2 = e3.cross(&e1);
        let spacing = 45f64.to_radians();
        let lead = spacing / std::f64::consts::TAU;
        let (mut th, mut ph, mut dir) =
            (0.0f64, rng.random_range(0.0..std::f64::consts::TAU), 1.0f64);
        let roll_sign = if rng.random::<bool>() { 1.0 } else { -1.0 };
        let mut turned = 0.0f64;
        // Spin: R_cam_obj = R_cam_world * roll_z * tilt_x * R_world_obj * spin_z, where
        // R_world_obj maps the model z axis to world up (y), model x to world x.
        let r_world_obj_up = Mat3::from_columns(&[Vec3::x(), -Vec3::z(), Vec3::y()]);
        // Drawn only for spin, so that the other profiles' random streams (and so their
        // occluders) are unchanged.
        let spin0: f64 = if p.motion == MotionProfile::Spin {
            rng.random_range(0.0..std::f64::consts::TAU)
        } else {
            0.0
        };
        let mut poses = Vec::with_capacity(p.frames);
        for (k, &f) in factors.iter().enumerate() {
            if p.motion == MotionProfile::Spin {
                let tau = turned;
                let tilt = 30f64.to_radians() * (0.35 * tau + phases[0]).sin();
                let roll = 15f64.to_radians() * (0.23 * tau + phases[1]).sin();
                rot = so3::orthonormalize(
                    &(t_cam_world.rotation
                        * so3::exp(&(Vec3::z() * roll))
                        * so3::exp(&(Vec3::x() * tilt))
                        * r_world_obj_up
                        * so3::exp(&(Vec3::z() * (spin0 + roll_sign * tau)))),
                );
            }
            // Translation follows the same clock as rotation (pauses pause both).
            let tau = turned;
            let off = Vec3::new(
                amp.x * (0.9 * tau + phases[0]).sin(),
                amp.y * (0.7 * tau + phases[1]).sin(),
                amp.z * (0.5 * tau + phases[2]).sin(),
            );
            let c_cam = t_cam_world.transform_point(&(centre_w + off));
            poses.push(Se3::new(rot, c_cam - rot * object.centre));
            let ds = step * f;
            if ds <= 0.0 {
                continue;
            }
            if p.motion == MotionProfile::Spin {
                turned += ds;
                continue;
            }
            // Advance the spiral target by arc length ds (bouncing at the poles)...
            let dph = ds / (lead * lead + th.sin().powi(2)).sqrt();
            ph += dph;
            th += dir * dph * lead;
            if th > std::f64::consts::PI {
                th = std::f64::consts::TAU - th;
                dir = -1.0;
                ph += spacing;
            } else if th < 0.0 {
                th = -th;
                dir = 1.0;
                ph += spacing;
            }
            let target = e3 * th.cos() + (e1 * ph.cos() + e2 * ph.sin()) * th.sin();
            // ...and turn the current view direction towards it by exactly ds.
            let d = rot.transpose() * v_cam;
            let a = d.cross(&target);
            let a = if a.norm() > 1e-12 {
                a.normalize()
            } else {
                e1.cross(&d).normalize()
            };
            let beta = 20f64.to_radians() * roll_sign * (0.05 * k as f64).cos().signum();
            let b = a * beta.cos() + d * beta.sin();
            rot = so3::orthonormalize(&(rot * so3::exp(&(b * -ds))));
            turned += ds;
        }
        let skin = texture_from(skin_texture(256, 0x5141));
        let mut occluders = Vec::new();
        // Partial occluders: hands sweeping across the object in front of it.
        let n = p.frames;
        let k = p.occluders;
        if k > 0 && n > 0 {
            let dur = (n / (k + 1)).clamp(15, 60).min(n);
            for i in 0..k {
                let centre = ((i as f64 + 0.5) / k as f64 * n as f64) as usize;
                let jitter = rng.random_range(-(dur as i64) / 4..=(dur as i64) / 4);
                let start =
                    (centre as i64 - dur as i64 / 2 + jitter).clamp(0, (n - dur) as i64) as usize;
                let alpha: f64 = rng.random_range(0.0..std::f64::consts::TAU);
                let lateral: f64 = rng.random_range(-0.7..0.7);
                let front: f64 = rng.random_range(0.06..0.16);
                let hand_scale: f64 = rng.random_range(0.85..1.15);
                let mesh = hand_mesh(hand_scale, skin.clone());
                let d = Vec3::new(alpha.cos(), alpha.sin(), 0.0);
                let perp = Vec3::new(-alpha.sin(), alpha.cos(), 0.0);
                let mut poses_o = vec![None; n];
                for (fr, slot) in poses_o.iter_mut().enumerate().skip(start).take(dur) {
                    let tau = (fr - start) as f64 / (dur.max(2) - 1) as f64;
                    let c = poses[fr].transform_point(&object.centre);
                    let z = (c.z - r - front).max(0.15);
                    let q = c * (z / c.z);
                    let rp = r * z / c.z;
                    let s = -(rp + 0.13 * hand_scale) + tau * (2.0 * rp + 0.46 * hand_scale);
                    let pos = q + perp * (lateral * rp) + d * s;
                    let y_axis = d;
                    let z_axis = Vec3::new(0.0, 0.0, -1.0);
                    let x_axis = y_axis.cross(&z_axis);
                    *slot = Some(Se3::new(Mat3::from_columns(&[x_axis, y_axis, z_axis]), pos));
                }
                occluders.push(Occluder {
                    mesh,
                    poses: poses_o,
                    window: (start, start + dur),
                    full: false,
                });
            }
        }
        if let Some((a, b)) = p.full_occlusion {
            occluders.push(full_occluder(&poses, &object, a, b, skin));
        }
        let light = Light::default();
        let background = render(
            &camera,
            &[
                RenderItem {
                    mesh: &table,
                    pose: t_cam_world,
                    id: ID_TABLE,
                },
                RenderItem {
                    mesh: &wall,
                    pose: t_cam_world,
                    id: ID_WALL,
                },
            ],
            &light,
        );
        Self {
            camera,
            t_cam_world,
            table,
            wall,
            object,
            poses,
            occluders,
            light,
            background,
        }
    }

    /// Number of frames.
    pub fn len(&self) -> usize {
        self.poses.len()
    }

    /// `true` when the sequence has no frames.
    pub fn is_empty(&self) -> bool {
        self.poses.is_empty()
    }

    /// Renders frame `i` at sub-frame time `s` (see [`Scene::items`]) over the cached background.
    pub fn render(&self, i: usize, s: f64) -> RenderOutput {
        crate::raster::render_over(
            &self.background,
            &self.camera,
            &self.items(i, s),
            &self.light,
        )
    }

    /// The render items of the moving things (object, occluders) of frame `i` at sub-frame time
    /// `s` in `[0, 1]` between frame `i - 1` (`s = 0`) and frame `i` (`s = 1`; motion blur
    /// renders several `s`). The table and wall are in [`Scene::background`].
    pub fn items(&self, i: usize, s: f64) -> Vec<RenderItem<'_>> {
        let lerp = |a: &Se3, b: &Se3| if s >= 1.0 { *b } else { a.interpolate(b, s) };
        let prev = i.saturating_sub(1);
        let mut items = vec![RenderItem {
            mesh: &self.object.mesh,
            pose: lerp(&self.poses[prev], &self.poses[i]),
            id: ID_OBJECT,
        }];
        for (k, o) in self.occluders.iter().enumerate() {
            let pose = match (o.poses[prev], o.poses[i]) {
                (Some(a), Some(b)) => Some(lerp(&a, &b)),
                (_, b) => b,
            };
            if let Some(pose) = pose {
                items.push(RenderItem {
                    mesh: &o.mesh,
                    pose,
                    id: ID_OCCLUDER.saturating_add(k as u8),
                });
            }
        }
        items
    }
}

/// A large flat hand held between the camera and the object over `[a, b)`, sized so the object's
/// bounding sphere is hidden with a 25 % margin; it slides in over the 6 frames before `a` and out
/// over the 6 frames from `b`.
fn full_occluder(
    poses: &[Se3],
    object: &SynthObject,
    a: usize,
    b: usize,
    tex: Arc<crate::Texture>,
) -> Occluder {
    let n = poses.len();
    const RAMP: usize = 6;
    // The largest cone the object subtends over the window decides the size.
    let half_angle = poses[a..b]
        .iter()
        .map(|t| {
            let c = t.transform_point(&object.centre);
            (object.radius / c.norm()).min(0.99).asin()
        })
        .fold(0.0, f64::max);
    let frac = 0.5;
    let dist = poses[a..b]
        .iter()
        .map(|t| t.transform_point(&object.centre).norm())
        .fold(f64::INFINITY, f64::min)
        * frac;
    let rho = dist * (half_angle * 1.25).tan() + 0.005;
    let palm = RenderMesh::ellipsoid(Vec3::new(rho, rho * 1.1, 0.015), 16, 48, tex.clone());
    let arm = RenderMesh::capsule(0.25, 0.035, tex);
    let rot_x_to_y = Se3::new(
        so3::exp(&Vec3::new(0.0, 0.0, std::f64::consts::FRAC_PI_2)),
        Vec3::zeros(),
    );
    let arm = moved(
        &arm,
        &(Se3::from_translation(Vec3::new(0.0, rho * 1.1 + 0.12, 0.0)) * rot_x_to_y),
    );
    let mesh = merge(vec![palm, arm]).detect_closed();
    let start = a.saturating_sub(RAMP);
    let end = (b + RAMP).min(n);
    let mut out = vec![None; n];
    for (fr, slot) in out.iter_mut().enumerate().take(end).skip(start) {
        let c = poses[fr].transform_point(&object.centre);
        let ray = c.normalize();
        let slide = if fr < a {
            (a - fr) as f64 / RAMP as f64
        } else if fr >= b {
            (fr + 1 - b) as f64 / RAMP as f64
        } else {
            0.0
        };
        // Disc plane perpendicular to the line of sight; the forearm reaches in from the top of
        // the image (camera -y).
        let z_axis = ray;
        let up = Vec3::new(0.0, -1.0, 0.0);
        let y_axis = (up - z_axis * up.dot(&z_axis)).normalize();
        let x_axis = y_axis.cross(&z_axis);
        let pos = ray * (c.norm() * frac) + x_axis * (slide * 2.4 * rho);
        let r = Mat3::from_columns(&[x_axis, y_axis, z_axis]);
        *slot = Some(Se3::new(so3::orthonormalize(&r), pos));
    }
    Occluder {
        mesh,
        poses: out,
        window: (a, b),
        full: true,
    }
}
