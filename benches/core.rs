//! Benchmarks of the numeric core on the paper's examples: one KNR tick, one model-based NR
//! tick, an EDMD fit on 2000 snapshots, and whole paper runs (identification included).
//!
//! Run: `cargo bench --bench core`. Figures go to BENCHMARKS.md as measured.

use criterion::{criterion_group, criterion_main, BatchSize, Criterion};
use knr::config::Config;
use knr::koopman::{self, Basis, FitSettings};
use knr::sim::{self, Method};
use std::hint::black_box;
use std::path::Path;

fn example(name: &str) -> Config {
    let path = format!("{}/config/{name}.yaml", env!("CARGO_MANIFEST_DIR"));
    Config::load(Path::new(&path)).expect("shipped config loads")
}

fn ticks(c: &mut Criterion) {
    for name in ["van_der_pol", "overhead_crane", "diff_drive"] {
        let cfg = example(name);
        let plant = cfg.plant.build();
        let model = sim::identify(&cfg, &*plant, &mut sim::run_rng(1, 0)).expect("fit");
        let mut knr = sim::knr_controller(&cfg, &model).expect("knr");
        let mut nr = sim::nr_controller(&cfg, plant.clone()).expect("nr");
        let x = cfg.plant.initial_state.clone();
        let m = cfg.plant.m();
        // a non-degenerate operating point: inputs at a quarter of the data box
        let u: Vec<f64> = (0..m)
            .map(|j| {
                cfg.koopman.explore_u_min[j]
                    + 0.25 * (cfg.koopman.explore_u_max[j] - cfg.koopman.explore_u_min[j])
            })
            .collect();
        let mut out = vec![0.0; m];
        c.bench_function(&format!("knr_tick/{name}"), |b| {
            b.iter(|| black_box(knr.step(black_box(1.0), black_box(&x), black_box(&u), &mut out)))
        });
        c.bench_function(&format!("nr_tick/{name}"), |b| {
            b.iter(|| black_box(nr.step(black_box(1.0), black_box(&x), black_box(&u), &mut out)))
        });
    }
}

fn edmd(c: &mut Criterion) {
    for name in ["van_der_pol", "diff_drive"] {
        let cfg = example(name);
        let plant = cfg.plant.build();
        // 10 trials x 2 s at 100 Hz = 2000 snapshot pairs
        let data = sim::collect_trials(&cfg, &*plant, &mut sim::run_rng(1, 0));
        assert_eq!(data.len(), 2000);
        let basis =
            Basis::new(&cfg.koopman.basis, &cfg.plant.states, &cfg.plant.inputs).expect("basis");
        let settings = FitSettings {
            ridge: cfg.koopman.ridge,
        };
        c.bench_function(&format!("edmd_fit_2000/{name}"), |b| {
            b.iter(|| {
                koopman::fit(
                    &basis,
                    black_box(&data),
                    0.01,
                    &cfg.plant.states,
                    &cfg.plant.inputs,
                    &settings,
                )
                .expect("fit")
            })
        });
    }
}

fn paper_runs(c: &mut Criterion) {
    let mut g = c.benchmark_group("paper_run");
    g.sample_size(20);
    for name in ["van_der_pol", "overhead_crane", "diff_drive"] {
        let cfg = example(name);
        for method in [Method::Knr, Method::Nr] {
            g.bench_function(format!("{}/{name}", method.name()), |b| {
                b.iter_batched(
                    || sim::run_rng(1, 0),
                    |mut rng| sim::run(&cfg, method, &mut rng).expect("run").mse,
                    BatchSize::SmallInput,
                )
            });
        }
    }
    g.finish();
}

criterion_group!(benches, ticks, edmd, paper_runs);
criterion_main!(benches);
