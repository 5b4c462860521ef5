//! Benchmarks of the numeric core on the paper's examples: one KNR tick, one model-based NR
//! tick, the paper's trials (2000 snapshots) and an EDMD fit of them, one update of the
//! recursive learner beside the batch refit of the same 2000-pair window (and the rebuild's
//! solve), and whole paper runs (identification included).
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
    for name in ["van_der_pol", "overhead_crane", "diff_drive"] {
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
        c.bench_function(&format!("trials_2000/{name}"), |b| {
            b.iter(|| sim::collect_trials(&cfg, &*plant, &mut sim::run_rng(1, 0)))
        });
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

/// One sample of the recursive learner (two lifts, rank-one updates), for each shipped basis,
/// beside the batch refit of the same window (2000 pairs, 20 s at 100 Hz) and the solve a
/// rebuild does off the tick.
fn recursive(c: &mut Criterion) {
    use knr::config::RlsInstrument;
    use knr::online::recursive::{Rls, RlsSettings};
    for name in ["van_der_pol", "overhead_crane", "diff_drive"] {
        let cfg = example(name);
        let plant = cfg.plant.build();
        let data = sim::collect_trials(&cfg, &*plant, &mut sim::run_rng(1, 0));
        let basis =
            Basis::new(&cfg.koopman.basis, &cfg.plant.states, &cfg.plant.inputs).expect("basis");
        let settings = FitSettings {
            ridge: cfg.koopman.ridge,
        };
        let (states, inputs) = (&cfg.plant.states, &cfg.plant.inputs);
        let model = koopman::fit(&basis, &data, 0.01, states, inputs, &settings).expect("fit");
        let pairs: Vec<(Vec<f64>, Vec<f64>, Vec<f64>)> = data
            .pairs()
            .map(|(x, u, xn)| (x.to_vec(), u.to_vec(), xn.to_vec()))
            .collect();
        let label = format!("{name} N={}", basis.dim());
        // the default (the lagged instrument) and least squares (`rls_instrument: none`)
        for instrument in [RlsInstrument::Lagged, RlsInstrument::None] {
            let rls_settings = RlsSettings {
                memory_s: cfg.koopman.rls_memory_s,
                trace_max: cfg.koopman.rls_trace_max,
                dt: cfg.controller.dt(),
                instrument,
            };
            let mut rls = Rls::new(
                basis.clone(),
                &model,
                &data,
                cfg.koopman.ridge,
                rls_settings,
            )
            .expect("rls");
            let kind = match instrument {
                RlsInstrument::Lagged => "",
                _ => "_least_squares",
            };
            let mut k = 0;
            c.bench_function(&format!("recursive_update{kind}/{label}"), |b| {
                b.iter(|| {
                    let (x, u, xn) = &pairs[k % pairs.len()];
                    k += 1;
                    black_box(rls.update(black_box(x), black_box(u), black_box(xn)))
                })
            });
            c.bench_function(&format!("recursive_solve{kind}/{label}"), |b| {
                b.iter(|| black_box(rls.estimate().solve()))
            });
        }
        c.bench_function(&format!("window_refit_2000/{label}"), |b| {
            b.iter(|| koopman::fit(&basis, black_box(&data), 0.01, states, inputs, &settings))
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

criterion_group!(benches, ticks, edmd, recursive, paper_runs);
criterion_main!(benches);
