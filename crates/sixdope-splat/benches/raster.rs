//! Criterion timings of forward and forward + backward of the CPU backend, with the `f64`
//! reference kernels ([`CpuBackend`]) and the `f32` kernels ([`CpuBackendF32`]), on the two
//! scenes of `common/scenes.rs` (20k splats in a 160x160 ROI; 100k splats at 640x480).
//!
//! `cargo bench -p sixdope-splat --bench raster` (a name filter after `--` selects benchmarks,
//! e.g. `-- 20k_f32`).

#[path = "common/scenes.rs"]
mod scenes;

/// The allocator the `sixdope` program uses, so the timings are the program's (glibc's malloc
/// hands the per-render buffers back to the kernel and page-faults them in again every render).
#[global_allocator]
static ALLOC: mimalloc::MiMalloc = mimalloc::MiMalloc;

use criterion::{Criterion, criterion_group, criterion_main};
use sixdope_splat::{Backend, CpuBackend, CpuBackendF32, CpuBackendWith, Precision};

fn bench(c: &mut Criterion) {
    for (name, model, cam, g) in [scenes::object_20k_160(), scenes::scene_100k_640()] {
        let r = CpuBackend.forward(&model, &cam).expect("renders");
        let cover = r
            .output
            .alpha
            .as_slice()
            .iter()
            .filter(|a| **a > 0.5)
            .count();
        println!(
            "{name}: {} visible, {} tile entries, {cover} px with alpha > 0.5, {} threads",
            r.saved.visible(),
            r.saved.intersections(),
            rayon::current_num_threads()
        );
        for (pname, precision) in [("f64", Precision::F64), ("f32", Precision::F32)] {
            // `CpuBackendWith` dispatches to the same code as `CpuBackend` / `CpuBackendF32`.
            let backend = CpuBackendWith { precision };
            c.bench_function(&format!("{name}_{pname}_forward"), |b| {
                b.iter(|| backend.forward(&model, &cam).expect("renders"))
            });
            c.bench_function(&format!("{name}_{pname}_forward_backward"), |b| {
                b.iter(|| {
                    let r = backend.forward(&model, &cam).expect("renders");
                    backend.backward(&model, &cam, &r, &g).expect("grads")
                })
            });
        }
    }
    // Keep the fixed-precision types in the build (they are what callers use).
    let _ = (CpuBackend, CpuBackendF32);
}

criterion_group! {
    name = benches;
    config = Criterion::default()
        .sample_size(10)
        .measurement_time(std::time::Duration::from_secs(4));
    targets = bench
}
criterion_main!(benches);
