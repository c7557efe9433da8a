//! Times forward and forward + backward of the two benchmark scenes with a plain loop and
//! reports wall time and process CPU time per iteration (useful on a loaded machine, where
//! criterion's wall-clock figures include time spent waiting for a core).
//!
//! `cargo run --release -p sixdope-splat --example raster_timing [iterations] [scene-filter]
//! [precision-filter]` (only scenes whose name contains `scene-filter` run, e.g. `20k`, and only
//! the kernels `f64` / `f32` that contain `precision-filter`). Both precisions run by default.

#[path = "../benches/common/scenes.rs"]
mod scenes;

/// The allocator the `sixdope` program uses, so the timings are the program's (glibc's malloc
/// hands the per-render buffers back to the kernel and page-faults them in again every render).
#[global_allocator]
static ALLOC: mimalloc::MiMalloc = mimalloc::MiMalloc;

use std::time::Instant;

use sixdope_splat::{Backend, CpuBackendWith, Precision};

fn cpu_seconds() -> f64 {
    // utime + stime of this process from /proc (Linux); 0 elsewhere.
    let Ok(s) = std::fs::read_to_string("/proc/self/stat") else {
        return 0.0;
    };
    let Some(rest) = s.rsplit(')').next() else {
        return 0.0;
    };
    let f: Vec<&str> = rest.split_whitespace().collect();
    let tick = 100.0;
    let get = |i: usize| f.get(i).and_then(|v| v.parse::<f64>().ok()).unwrap_or(0.0);
    (get(11) + get(12)) / tick
}

fn main() {
    let iters: usize = std::env::args()
        .nth(1)
        .and_then(|a| a.parse().ok())
        .unwrap_or(20);
    let filter = std::env::args().nth(2).unwrap_or_default();
    let pfilter = std::env::args().nth(3).unwrap_or_default();
    type Scene = fn() -> (
        &'static str,
        sixdope_splat::SplatModel,
        sixdope_splat::RenderCamera,
        sixdope_splat::OutputGrads,
    );
    let all: [(&str, Scene); 2] = [
        ("object_20k_160", scenes::object_20k_160),
        ("scene_100k_640", scenes::scene_100k_640),
    ];
    for (name, make) in all {
        if !name.contains(&filter) {
            continue;
        }
        let (name, model, cam, g) = make();
        for (pname, precision) in [("f64", Precision::F64), ("f32", Precision::F32)] {
            if !pname.contains(&pfilter) {
                continue;
            }
            time_scene(
                name,
                pname,
                CpuBackendWith { precision },
                iters,
                &model,
                &cam,
                &g,
            );
        }
    }
}

fn time_scene(
    name: &str,
    pname: &str,
    backend: CpuBackendWith,
    iters: usize,
    model: &sixdope_splat::SplatModel,
    cam: &sixdope_splat::RenderCamera,
    g: &sixdope_splat::OutputGrads,
) {
    {
        let r = backend.forward(model, cam).expect("renders");
        let cover = r
            .output
            .alpha
            .as_slice()
            .iter()
            .filter(|a| **a > 0.5)
            .count();
        let (w, h) = r.output.alpha.size();
        println!(
            "{name} ({pname}): {} of {} splats visible, {} tile entries, {cover} of {} px with alpha > 0.5",
            r.saved.visible(),
            model.len(),
            r.saved.intersections(),
            w * h
        );
        let (cand, live, pairs) = r.saved.work();
        println!(
            "  work: {cand} candidate splat-pixel visits, {live} to unsaturated pixels, \
             {pairs} composited pairs"
        );
        for with_backward in [false, true] {
            let (t0, c0) = (Instant::now(), cpu_seconds());
            let mut best = f64::INFINITY;
            for _ in 0..iters {
                let t1 = Instant::now();
                let r = backend.forward(model, cam).expect("renders");
                if with_backward {
                    std::hint::black_box(backend.backward(model, cam, &r, g).expect("grads"));
                }
                std::hint::black_box(r);
                best = best.min(t1.elapsed().as_secs_f64());
            }
            let wall = t0.elapsed().as_secs_f64() / iters as f64;
            let cpu = (cpu_seconds() - c0) / iters as f64;
            println!(
                "  {:<17} wall {:8.2} ms/iter (best {:8.2}), CPU {:8.2} ms/iter ({} rayon threads)",
                if with_backward {
                    "forward+backward"
                } else {
                    "forward"
                },
                wall * 1e3,
                best * 1e3,
                cpu * 1e3,
                rayon::current_num_threads()
            );
        }
    }
}
