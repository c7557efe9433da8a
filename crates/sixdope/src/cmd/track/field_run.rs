//! The object field's side of a `sixdope track` run: keyframes handed to the
//! `FieldWorker`, refined poses handed back to the tracker, and the final exports
//! (`OUT/gaussians.ply`, `OUT/mesh.ply` by TSDF fusion of rendered keyframe depth).

use std::path::{Path, PathBuf};
use std::time::Instant;

use sixdope_geom::{ObjectInCamera, Vec3};
use sixdope_track::Tracker;
use sixdope_track::field::{FieldEvent, FieldWorker, KeyframeInput};

use super::{FieldOptions, FieldSummary, RoundLanded};

/// The object field running beside the tracker during one run.
pub(super) struct FieldRun {
    opts: FieldOptions,
    worker: Option<FieldWorker>,
    out: PathBuf,
    start: Instant,
    summary: FieldSummary,
    /// Keyframes sent since the last synchronous round.
    since_round: usize,
    /// File stem of each keyframe sent, by id.
    stems: std::collections::BTreeMap<usize, String>,
    /// Measured silhouettes of tracked frames from distinct viewpoints, with the direction from
    /// the object towards the camera (object frame) and the pose: they carve the free space
    /// of the closed mesh ([`fuse_mesh`]).
    silhouettes: Vec<(Vec3, sixdope_eval::Silhouette, ObjectInCamera)>,
}

/// Resolution reduction of the kept silhouettes (half: a quarter of the pixels).
const SILHOUETTE_FACTOR: usize = 2;
/// At most this many silhouettes are kept (about 230 KB each for 640x480 frames).
const MAX_SILHOUETTES: usize = 64;
/// A frame's silhouette is kept when its viewing direction differs from every kept one's by at
/// least this much (radians): nearby views carve almost the same free space.
const SILHOUETTE_MIN_ANGLE: f64 = 3.0 * std::f64::consts::PI / 180.0;
/// Margin of the carving around the object pixels, in reduced pixels: masks and poses err by a
/// pixel or two at the outline.
const CARVE_MARGIN_PX: usize = 1;

impl FieldRun {
    pub(super) fn new(opts: FieldOptions, out: &Path, start: Instant) -> Self {
        let worker = FieldWorker::spawn(opts.config.clone(), opts.worker.clone());
        Self {
            opts,
            worker: Some(worker),
            out: out.to_path_buf(),
            start,
            summary: FieldSummary::default(),
            since_round: 0,
            stems: Default::default(),
            silhouettes: Vec::new(),
        }
    }

    pub(super) fn warn(&mut self, bar: &indicatif::ProgressBar, msg: String) {
        bar.suspend(|| eprintln!("warning: object field: {msg}"));
        if self.summary.warnings.len() < 50 {
            self.summary.warnings.push(msg);
        }
    }

    /// Hands the tracker's new keyframe `id` (the frame just processed) to the field.
    pub(super) fn send_keyframe(
        &mut self,
        tracker: &Tracker,
        id: usize,
        f: &sixdope_io::sequence::Frame,
        mask: Option<&sixdope_geom::Image<bool>>,
        pose: &ObjectInCamera,
    ) {
        let Some(worker) = &self.worker else { return };
        let Some(mask) = mask else {
            // First-mask-only runs have no observed mask for later keyframes.
            return;
        };
        if !tracker.keyframes().iter().any(|k| k.id == id) {
            return;
        }
        let kf = KeyframeInput {
            id,
            rgb: f.rgb.clone(),
            depth: f.depth.clone(),
            mask: mask.clone(),
            camera: f.camera,
            t_cam_obj: *pose.se3(),
        };
        match worker.add_keyframe(kf) {
            Ok(()) => {
                self.summary.keyframes_sent += 1;
                self.since_round += 1;
                self.stems.insert(id, f.stem.clone());
            }
            Err(e) => {
                self.worker = None;
                self.warn(
                    &indicatif::ProgressBar::hidden(),
                    format!("{e}; field stopped"),
                );
                return;
            }
        }
        // Keyframe poses the tracker's graph moved since they were sent.
        if tracker.config().optimize_keyframes {
            for k in tracker
                .keyframes()
                .iter()
                .filter(|k| !k.fixed && k.id != id)
            {
                let t_cam_obj = k.pose.inverse();
                let _ = worker.set_keyframe_pose(k.id, t_cam_obj);
            }
        }
    }

    /// Keeps the measured silhouette of a well-tracked frame (`mask` observed or propagated,
    /// `pose` its tracked `T_cam_obj`) for the closed mesh, when its viewpoint is new enough.
    pub(super) fn note_silhouette(
        &mut self,
        f: &sixdope_io::sequence::Frame,
        mask: Option<&sixdope_geom::Image<bool>>,
        pose: &ObjectInCamera,
    ) {
        if !self.opts.closed_mesh || self.silhouettes.len() >= MAX_SILHOUETTES {
            return;
        }
        let Some(mask) = mask else { return };
        let cam = pose.inverse().translation();
        let n = cam.norm();
        if !(n.is_finite() && n > 0.0) {
            return;
        }
        let dir = cam / n;
        let cos_min = SILHOUETTE_MIN_ANGLE.cos();
        if self
            .silhouettes
            .iter()
            .any(|(d, _, _)| d.dot(&dir) > cos_min)
        {
            return;
        }
        if let Ok(s) =
            sixdope_eval::Silhouette::from_frame(mask, &f.depth, &f.camera, SILHOUETTE_FACTOR)
            && s.object_pixels() > 0
        {
            self.silhouettes.push((dir, s, *pose));
        }
    }

    /// Synchronous round when due, then hands every refined keyframe pose to the tracker
    /// (`frame`: the index of the frame it just processed). Returns the newest model when a
    /// round finished since the last call.
    pub(super) fn update(
        &mut self,
        tracker: &mut Tracker,
        frame: usize,
        bar: &indicatif::ProgressBar,
    ) -> Option<std::sync::Arc<sixdope_splat::SplatModel>> {
        let worker = self.worker.as_ref()?;
        if self.opts.worker.manual
            && self.since_round >= self.opts.worker.round_every_keyframes.max(1)
            && self.summary.keyframes_sent >= self.opts.worker.min_keyframes
        {
            self.since_round = 0;
            // The report also arrives as an event, handled below.
            if let Err(e) = worker.run_round_now() {
                self.summary.rounds_dropped += 1;
                let msg = format!("synchronous round: {e}");
                self.warn(bar, msg);
            }
        }
        let events = self.worker.as_ref()?.poll();
        let mut newest = None;
        for ev in events {
            match ev {
                FieldEvent::Round { report, model } => {
                    self.summary.rounds += 1;
                    self.summary.splats = model.len();
                    self.summary.kept_at_registration += report.kept_at_registration.len();
                    self.summary.registration_failures += report.registration_failures.len();
                    if self.summary.first_round_s.is_none() {
                        self.summary.first_round_s = Some(report.duration.as_secs_f64());
                        self.summary.first_round_done_at_s =
                            Some(self.start.elapsed().as_secs_f64());
                    }
                    // Keyframes the tracker dropped meanwhile are simply not found; those it
                    // added while the round ran move with the newest refined one, and the
                    // field starts from where they moved.
                    let poses: Vec<(usize, ObjectInCamera)> = report
                        .poses
                        .iter()
                        .map(|(id, p)| (*id, ObjectInCamera::from_se3(*p)))
                        .collect();
                    match tracker.apply_refined_keyframes(&poses) {
                        Ok(r) => {
                            self.summary.poses_applied += r.applied;
                            self.summary.poses_carried += r.carried.len();
                            self.summary.rounds_landed.push(RoundLanded {
                                round: report.round,
                                keyframes: r.applied,
                                carried: r.carried.len(),
                                seconds: report.duration.as_secs_f64(),
                                landed_at_s: self.start.elapsed().as_secs_f64(),
                                frame,
                            });
                            if let Some(w) = &self.worker {
                                for (id, p) in &r.carried {
                                    let _ = w.set_keyframe_pose(*id, *p.se3());
                                }
                            }
                        }
                        Err(e) => self.warn(bar, format!("round {}: {e}", report.round)),
                    }
                    if self.opts.save_every_round {
                        let dir = self.out.join("rounds");
                        let path = dir.join(format!("gaussians_{}.ply", report.round));
                        let data = sixdope_track::field::export_ply(&model);
                        if let Err(e) = std::fs::create_dir_all(&dir)
                            .map_err(anyhow::Error::from)
                            .and_then(|()| {
                                sixdope_io::gaussian_ply::write_gaussian_ply(&path, &data)
                                    .map_err(anyhow::Error::from)
                            })
                        {
                            self.warn(bar, format!("cannot write {}: {e}", path.display()));
                        }
                    }
                    newest = Some(model);
                }
                FieldEvent::RoundDropped { reason } => {
                    if !self.opts.worker.manual {
                        self.summary.rounds_dropped += 1;
                    }
                    if self.summary.warnings.len() < 50 {
                        self.summary
                            .warnings
                            .push(format!("round dropped: {reason}"));
                    }
                }
                FieldEvent::KeyframeSkipped { id, reason } => {
                    if self.summary.warnings.len() < 50 {
                        self.summary
                            .warnings
                            .push(format!("keyframe {id} skipped: {reason}"));
                    }
                }
            }
        }
        newest
    }

    /// Final round, then `gaussians.ply` and `mesh.ply`. Every failure is a warning.
    pub(super) fn finish(mut self, progress: bool) -> FieldSummary {
        let t0 = Instant::now();
        let bar = indicatif::ProgressBar::hidden();
        let Some(worker) = self.worker.take() else {
            return self.summary;
        };
        if progress {
            eprintln!("object field: final round and exports...");
        }
        let field = match worker.finish(true) {
            Ok(f) => f,
            Err(e) => {
                self.warn(&bar, format!("{e}"));
                return self.summary;
            }
        };
        self.summary.final_round_s = t0.elapsed().as_secs_f64();
        self.summary.keyframe_poses = field
            .keyframe_poses()
            .into_iter()
            .filter_map(|(id, p)| Some((self.stems.get(&id)?.clone(), p)))
            .collect();
        // The field's final keyframe poses, beside the tracked ones of `poses/` (same format).
        if !self.summary.keyframe_poses.is_empty() {
            let dir = self.out.join("keyframe_poses");
            let written = std::fs::create_dir_all(&dir)
                .map_err(anyhow::Error::from)
                .and_then(|()| {
                    for (stem, p) in &self.summary.keyframe_poses {
                        let path = dir.join(format!("{stem}.txt"));
                        sixdope_io::pose::write_pose(&path, &ObjectInCamera::from_se3(*p))?;
                    }
                    Ok(())
                });
            if let Err(e) = written {
                self.warn(&bar, format!("cannot write {}: {e}", dir.display()));
            }
        }
        if self.opts.save_every_round && field.rounds() > self.summary.rounds {
            // The final round (its event went with the worker): round numbers start at 1.
            let dir = self.out.join("rounds");
            let path = dir.join(format!("gaussians_{}.ply", field.rounds()));
            if let Err(e) = std::fs::create_dir_all(&dir)
                .map_err(anyhow::Error::from)
                .and_then(|()| {
                    sixdope_io::gaussian_ply::write_gaussian_ply(&path, &field.export_ply())
                        .map_err(anyhow::Error::from)
                })
            {
                self.warn(&bar, format!("cannot write {}: {e}", path.display()));
            }
        }
        self.summary.rounds = field.rounds();
        self.summary.splats = field.model().len();
        if field.model().is_empty() {
            self.warn(
                &bar,
                "no splats: gaussians.ply and mesh.ply not written".into(),
            );
            self.summary.finish_s = t0.elapsed().as_secs_f64();
            return self.summary;
        }
        let ply = self.out.join("gaussians.ply");
        if let Err(e) = sixdope_io::gaussian_ply::write_gaussian_ply(&ply, &field.export_ply()) {
            self.warn(&bar, format!("{e}"));
        }
        let t_mesh = Instant::now();
        let fused = fuse_mesh(&field, self.opts.closed_mesh, &self.silhouettes);
        // Empty unless the mesh is closed (`note_silhouette` keeps none otherwise).
        self.summary.mesh_silhouettes = self.silhouettes.len();
        self.summary.mesh_s = t_mesh.elapsed().as_secs_f64();
        match fused {
            Ok(mesh) if !mesh.vertices.is_empty() => {
                let path = self.out.join("mesh.ply");
                match sixdope_io::mesh::write_ply(&path, &mesh) {
                    Ok(()) => self.summary.mesh_vertices = mesh.vertices.len(),
                    Err(e) => self.warn(&bar, format!("{e}")),
                }
            }
            Ok(_) => self.warn(&bar, "TSDF fusion gave an empty mesh".into()),
            Err(e) => self.warn(&bar, format!("mesh: {e:#}")),
        }
        self.summary.finish_s = t0.elapsed().as_secs_f64();
        self.summary
    }
}

/// TSDF truncation of [`fuse_mesh`], in voxels: five, the default of 2DGS's own TSDF mesh
/// extraction (fusion of rendered depth, as here). On mustard0 three voxels left more of the
/// surface open where views graze it: Chamfer distance after ICP 0.399-0.401 cm with three,
/// 0.370-0.374 cm with five (three runs each).
const TRUNCATION_VOXELS: f64 = 5.0;

/// TSDF fusion of the field's rendered depth at every keyframe viewpoint (object frame), then
/// marching cubes: the mesh of `OUT/mesh.ply`, with vertex colours from the keyframes' RGB.
/// `closed`: where no depth saw the object, the `silhouettes` (measured masks at tracked poses)
/// carve the free space and the mesh closes along their visual hull; free pockets inside the
/// object are filled ([`sixdope_eval::TsdfVolume::extract_closed_mesh`]). On mustard0 (60 % of
/// the surface observed) that took the Chamfer distance from 0.506 to 0.418 cm (after ICP 0.367
/// to 0.301); closing along the *field's* outline instead, as before, gave 0.548 cm, since the
/// field ends where its splats end and its outline cut the unseen back off.
fn fuse_mesh(
    field: &sixdope_track::field::ObjectField,
    closed: bool,
    silhouettes: &[(Vec3, sixdope_eval::Silhouette, ObjectInCamera)],
) -> anyhow::Result<sixdope_geom::TriMesh> {
    let (centre, radius) = field.bounds();
    anyhow::ensure!(
        radius.is_finite() && radius > 0.0 && centre.iter().all(|c| c.is_finite()),
        "bad object bounds (centre {centre:?}, radius {radius} m)"
    );
    let half = Vec3::repeat(radius * 1.2);
    let voxel = (radius / 64.0).clamp(0.0015, 0.004);
    let mut vol = sixdope_eval::TsdfVolume::new(
        centre - half,
        centre + half,
        voxel,
        TRUNCATION_VOXELS * voxel,
    )?;
    // Keyframe viewpoints plus virtual ones between them (icosahedron anchors within 45 degrees
    // of a keyframe's direction), which fill the gaps between keyframes.
    let mut views = field.keyframe_depths()?;
    views.extend(field.virtual_depths(0, 45f64.to_radians(), 0.7 * voxel)?);
    for kf in views {
        // Only rays with (almost) no splat carve free space; those with some opacity but no
        // surface depth measure nothing (carving them would cut holes through a thin field).
        let mask = kf
            .alpha
            .map(|a| *a >= sixdope_track::field::EMPTY_BELOW_ALPHA);
        vol.integrate(
            &kf.depth,
            Some(&kf.rgb),
            Some(&mask),
            &kf.camera,
            &ObjectInCamera::from_se3(kf.t_cam_obj),
        )?;
    }
    if closed {
        // Where no depth saw the object, the measured masks bound it: the closure follows
        // their visual hull (the field's own outline would end where its splats end).
        for (_, s, pose) in silhouettes {
            vol.carve_unobserved(s, CARVE_MARGIN_PX, pose)?;
        }
    }
    Ok(if closed {
        vol.extract_closed_mesh()
    } else {
        vol.extract_mesh()
    })
}
