//! The object field in its own thread: the tracker sends keyframes over a channel and polls the
//! refined keyframe poses without ever blocking; the first round starts once the field holds enough
//! keyframes, later ones every N new keyframes or T seconds.
//! [`FieldWorker::run_round_now`] gives the paper's synchronous mode (`--sync`).

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{self, Receiver, RecvTimeoutError, Sender};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use sixdope_geom::{PinholeCamera, Se3};
use sixdope_splat::{CameraLight, RenderOutput, Roi, SplatModel};

use super::{FieldConfig, FieldError, KeyframeInput, ObjectField, RoundReport, render_lit};

/// When the worker starts a round.
#[derive(Debug, Clone, PartialEq)]
pub struct WorkerConfig {
    /// A round starts once this many keyframes arrived since the last one (N).
    ///
    /// Rounds without new keyframes were tried (2026-12-25, a temporary switch, not kept): the
    /// synthetic tomato-soup can adds no keyframe between frames 139 and 225, and more rounds
    /// on the same views do lower the rotation error of its keyframes (`examples/field_floor.rs`
    /// with the can's 24 keyframes from the tracker's poses, `--rounds 3`: 3.34 -> 2.39 ->
    /// 2.09 -> 1.88 deg, 0.70 -> 1.01 mm), but a synchronous round every 20 frames without one
    /// (`sixdope bench bench/synthetic.toml --sync --only tomato`) gave ADD 96.63 against 96.37
    /// (`--no-field` 96.82) and a Chamfer distance of 0.410 cm against 0.175.
    pub round_every_keyframes: usize,
    /// ... or when this much time passed since the last round and a keyframe is pending (T).
    /// The first round waits for neither: it starts as soon as the field holds
    /// [`min_keyframes`](Self::min_keyframes), since an early model is worth most to the track.
    /// With the default 1 s the later rounds follow each other while new keyframes come. (8 s
    /// and 5 keyframes landed mustard0's first round at frame ~250 rather than ~205; on the
    /// synthetic suite, whose 300 frames take about 10 s, waiting 1 s for the first round gave
    /// it 5 keyframes and left three of four sequences level with the tracker alone.)
    pub round_every: Duration,
    /// No round before the field holds this many keyframes.
    pub min_keyframes: usize,
    /// Rounds start only on [`FieldWorker::run_round_now`] (synchronous mode).
    pub manual: bool,
    /// Threads of the field's own rayon pool (0: share the global pool), so that the field
    /// leaves cores to the tracker.
    pub threads: usize,
    /// Run the field's threads at the lowest scheduling priority (`SCHED_IDLE` on Linux): the
    /// field then takes only the CPU time the tracker leaves idle, so it does not slow the
    /// per-frame tracking on a machine with few cores; with idle cores it runs at full speed.
    /// Where the OS refuses, the field runs at normal priority.
    pub low_priority: bool,
    /// Largest share of wall-clock time spent in ordinary rounds, in `(0, 1]`: after a round
    /// that took `d`, the next one starts no earlier than `d * (1 / duty - 1)` later. 1 (the
    /// default) runs rounds back to back while keyframes are pending: the field's idle priority
    /// already gives the tracker every core it asks for. On mustard0 (2 cores) that put the
    /// second round's poses into the track at frame ~400 instead of ~640 (ADD AUC 94.5 against
    /// 93.5 with 0.5) at the same time per frame within the run-to-run spread (26.0 against
    /// 24.7 ms without the field, mean of 3 runs each). Lower it on a machine where a busy field
    /// does slow the tracker (shared caches, a hyperthread sibling). Synchronous rounds and the
    /// final round ignore it.
    pub duty: f64,
}

impl Default for WorkerConfig {
    fn default() -> Self {
        Self {
            round_every_keyframes: 5,
            round_every: Duration::from_secs(1),
            min_keyframes: 3,
            manual: false,
            threads: 1,
            low_priority: true,
            duty: 1.0,
        }
    }
}

/// What the worker reports back.
#[derive(Debug, Clone)]
pub enum FieldEvent {
    /// A round finished: its report (with the refined `T_cam_obj` of every keyframe) and a
    /// snapshot of the splats (e.g. for `--save-every-round`).
    Round {
        /// The report.
        report: RoundReport,
        /// The splats after the round (object frame).
        model: Arc<SplatModel>,
    },
    /// A round was dropped (NaN / divergence / bad input): nothing changed.
    RoundDropped {
        /// Why.
        reason: String,
    },
    /// A keyframe was not accepted (e.g. no valid depth in its mask).
    KeyframeSkipped {
        /// Keyframe id.
        id: usize,
        /// Why.
        reason: String,
    },
}

/// The splats and the light of the last finished round.
type Latest = (Arc<SplatModel>, CameraLight);

enum Cmd {
    Keyframe(Box<KeyframeInput>),
    SetPose(usize, Se3),
    RunNow(Sender<Result<RoundReport, String>>),
    /// Stop after the ordinary round in progress (cut short) and hand the field back.
    Finish,
}

/// Handle of the field thread. Dropping it stops the thread after its current round.
pub struct FieldWorker {
    tx: Sender<Cmd>,
    /// Set by [`FieldWorker::finish`]: the ordinary round in progress stops early.
    stop: Arc<AtomicBool>,
    events: Receiver<FieldEvent>,
    latest: Arc<Mutex<Latest>>,
    handle: Option<JoinHandle<ObjectField>>,
}

/// Lowers the calling thread to the lowest priority there is (best effort: a refusal leaves it as
/// it is, and the field only competes more with the tracker). On Linux that is the `SCHED_IDLE`
/// policy: any waking normal thread preempts it at once, so the tracker's worker threads never
/// wait for a field time slice to end (niceness 19 alone still delays each wakeup by up to a
/// scheduler slice); elsewhere the lowest priority of the thread's policy.
fn lower_priority() {
    #[cfg(any(target_os = "linux", target_os = "android"))]
    {
        use thread_priority::unix::{
            NormalThreadSchedulePolicy, ThreadSchedulePolicy, set_thread_priority_and_policy,
            thread_native_id,
        };
        let idle = ThreadSchedulePolicy::Normal(NormalThreadSchedulePolicy::Idle);
        if set_thread_priority_and_policy(
            thread_native_id(),
            thread_priority::ThreadPriority::Min,
            idle,
        )
        .is_ok()
        {
            return;
        }
    }
    let _ = thread_priority::set_current_thread_priority(thread_priority::ThreadPriority::Min);
}

impl FieldWorker {
    /// Starts the thread with an empty field.
    pub fn spawn(config: FieldConfig, worker: WorkerConfig) -> Self {
        let (tx, rx) = mpsc::channel();
        let (etx, events) = mpsc::channel();
        let latest = Arc::new(Mutex::new((
            Arc::new(SplatModel::new()),
            CameraLight::default(),
        )));
        let shared = Arc::clone(&latest);
        let stop = Arc::new(AtomicBool::new(false));
        let stop_flag = Arc::clone(&stop);
        let handle = std::thread::Builder::new()
            .name("sixdope-field".into())
            .spawn(move || {
                let low = worker.low_priority;
                if low {
                    lower_priority();
                }
                let mut field = ObjectField::new(config);
                field.set_stop_flag(stop_flag);
                let pool = (worker.threads > 0)
                    .then(|| {
                        rayon::ThreadPoolBuilder::new()
                            .num_threads(worker.threads)
                            .thread_name(|i| format!("sixdope-field-{i}"))
                            .start_handler(move |_| {
                                if low {
                                    lower_priority();
                                }
                            })
                            .build()
                            .ok()
                    })
                    .flatten();
                match pool {
                    Some(p) => p.install(|| worker_loop(field, worker, rx, etx, shared)),
                    None => worker_loop(field, worker, rx, etx, shared),
                }
            })
            .ok();
        Self {
            tx,
            stop,
            events,
            latest,
            handle,
        }
    }

    /// Hands a keyframe to the field (never blocks). `t_cam_obj` is the tracker's current pose.
    pub fn add_keyframe(&self, kf: KeyframeInput) -> Result<(), FieldError> {
        self.tx
            .send(Cmd::Keyframe(Box::new(kf)))
            .map_err(|_| FieldError::WorkerGone)
    }

    /// Tells the field that the tracker moved keyframe `id` (never blocks).
    pub fn set_keyframe_pose(&self, id: usize, t_cam_obj: Se3) -> Result<(), FieldError> {
        self.tx
            .send(Cmd::SetPose(id, t_cam_obj))
            .map_err(|_| FieldError::WorkerGone)
    }

    /// Every event since the last call (never blocks).
    pub fn poll(&self) -> Vec<FieldEvent> {
        self.events.try_iter().collect()
    }

    /// The refined keyframe poses `(id, T_cam_obj)` of the rounds finished since the last poll
    /// (later rounds override earlier ones); other events are dropped. Never blocks.
    pub fn poll_poses(&self) -> Vec<(usize, Se3)> {
        let mut out: Vec<(usize, Se3)> = Vec::new();
        for e in self.poll() {
            if let FieldEvent::Round { report, .. } = e {
                for (id, p) in report.poses {
                    match out.iter_mut().find(|(i, _)| *i == id) {
                        Some(slot) => slot.1 = p,
                        None => out.push((id, p)),
                    }
                }
            }
        }
        out
    }

    /// Synchronous mode: runs a round on every keyframe sent so far and waits for it. The
    /// report is also sent as an event.
    pub fn run_round_now(&self) -> Result<RoundReport, FieldError> {
        let (rtx, rrx) = mpsc::channel();
        self.tx
            .send(Cmd::RunNow(rtx))
            .map_err(|_| FieldError::WorkerGone)?;
        rrx.recv()
            .map_err(|_| FieldError::WorkerGone)?
            .map_err(FieldError::Diverged)
    }

    /// The splats of the last finished round.
    pub fn snapshot(&self) -> Arc<SplatModel> {
        self.latest().0
    }

    /// The scene's light learnt in the last finished round (camera frame).
    pub fn light(&self) -> CameraLight {
        self.latest().1
    }

    fn latest(&self) -> Latest {
        let g = self
            .latest
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner);
        (Arc::clone(&g.0), g.1)
    }

    /// Renders the last finished round's splats from `camera` at `t_cam_obj` (in the caller's
    /// thread; never waits for a running round).
    pub fn render(
        &self,
        camera: &PinholeCamera,
        t_cam_obj: &Se3,
        roi: Option<Roi>,
    ) -> Result<RenderOutput, FieldError> {
        let (model, light) = self.latest();
        render_lit(&model, &light, camera, t_cam_obj, roi)
    }

    /// Stops the thread (the ordinary round in progress ends early, as if out of time) and
    /// returns the field, after a final round on the keyframes that arrived since the last round
    /// when `final_round` ([`ObjectField::run_final_round`], within its wall-clock budget), e.g.
    /// to export `gaussians.ply` and the keyframe depths for `mesh.ply`. The final round runs on
    /// the calling thread, at its priority and with the global thread pool: the tracking is over,
    /// so it gets the whole machine instead of the field's idle-priority thread.
    pub fn finish(mut self, final_round: bool) -> Result<ObjectField, FieldError> {
        self.stop.store(true, Ordering::Relaxed);
        let _ = self.tx.send(Cmd::Finish);
        let h = self.handle.take().ok_or(FieldError::WorkerGone)?;
        let mut field = h.join().map_err(|_| FieldError::WorkerGone)?;
        if final_round && field.pending_keyframes() > 0 {
            match field.run_final_round() {
                Ok(_) => {
                    if let Ok(mut g) = self.latest.lock() {
                        *g = (Arc::new(field.model().clone()), *field.light());
                    }
                }
                Err(e) => eprintln!("warning: object field final round dropped: {e}"),
            }
        }
        Ok(field)
    }
}

fn worker_loop(
    mut field: ObjectField,
    wc: WorkerConfig,
    rx: Receiver<Cmd>,
    events: Sender<FieldEvent>,
    latest: Arc<Mutex<Latest>>,
) -> ObjectField {
    // None before the first round, which is due as soon as the field holds `min_keyframes`
    // (every keyframe wakes the loop).
    let mut last_round: Option<Instant> = None;
    // After a dropped round, wait for N more keyframes (or T) before trying again.
    let mut threshold = wc.round_every_keyframes;
    let run = |field: &mut ObjectField, events: &Sender<FieldEvent>| {
        let r = field.run_round();
        match &r {
            Ok(report) => {
                let model = Arc::new(field.model().clone());
                if let Ok(mut g) = latest.lock() {
                    *g = (Arc::clone(&model), *field.light());
                }
                let _ = events.send(FieldEvent::Round {
                    report: report.clone(),
                    model,
                });
            }
            Err(e) => {
                eprintln!("warning: object field round dropped: {e}");
                let _ = events.send(FieldEvent::RoundDropped {
                    reason: e.to_string(),
                });
            }
        }
        r
    };
    let duty = if wc.duty.is_finite() && wc.duty > 0.0 {
        wc.duty.min(1.0)
    } else {
        1.0
    };
    // No ordinary round before this (the duty cycle's rest after the previous one).
    let mut resume_at = Instant::now();
    loop {
        let rest = resume_at.saturating_duration_since(Instant::now());
        let wait = wc
            .round_every
            .checked_sub(last_round.map_or(Duration::ZERO, |t| t.elapsed()))
            .unwrap_or(Duration::ZERO)
            .max(rest)
            .max(Duration::from_millis(5));
        // Everything queued is handled before a round may start: keyframes that came while the
        // last round ran, and the poses the tracker moved (e.g. carried with that round's
        // result) go into the next round together, not one command per round.
        let first = match rx.recv_timeout(wait) {
            Ok(cmd) => Some(cmd),
            Err(RecvTimeoutError::Timeout) => None,
            Err(RecvTimeoutError::Disconnected) => return field,
        };
        for cmd in first
            .into_iter()
            .chain(std::iter::from_fn(|| rx.try_recv().ok()))
        {
            match cmd {
                Cmd::Keyframe(kf) => {
                    let id = kf.id;
                    if let Err(e) = field.add_keyframe(*kf) {
                        eprintln!("warning: object field skipped keyframe {id}: {e}");
                        let _ = events.send(FieldEvent::KeyframeSkipped {
                            id,
                            reason: e.to_string(),
                        });
                    }
                }
                Cmd::SetPose(id, p) => {
                    field.set_keyframe_pose(id, p);
                }
                Cmd::RunNow(reply) => {
                    let r = run(&mut field, &events);
                    last_round = Some(Instant::now());
                    let _ = reply.send(r.map_err(|e| e.to_string()));
                }
                Cmd::Finish => return field,
            }
        }
        // Stopping: the keyframes still to come go to the caller's final round.
        if field.stop_requested() {
            continue;
        }
        if wc.manual || field.num_keyframes() < wc.min_keyframes || field.pending_keyframes() == 0 {
            continue;
        }
        let due = field.pending_keyframes() >= threshold
            || last_round.is_none_or(|t| t.elapsed() >= wc.round_every);
        if due && Instant::now() >= resume_at {
            let started = Instant::now();
            let r = run(&mut field, &events);
            resume_at = Instant::now() + started.elapsed().mul_f64(1.0 / duty - 1.0);
            threshold = match r {
                Ok(_) => wc.round_every_keyframes,
                Err(_) => field.pending_keyframes() + wc.round_every_keyframes,
            };
            last_round = Some(Instant::now());
        }
    }
}
