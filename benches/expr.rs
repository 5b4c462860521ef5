//! Expression evaluation benchmarks: our compiled tapes vs. exmex on the same lifts.
//!
//! Run: `cargo bench --bench expr -- --warm-up-time 1 --measurement-time 3`

use std::hint::black_box;

use criterion::{criterion_group, criterion_main, Criterion};
use exmex::prelude::*;
use knr::expr::Program;

const CAR_BASIS: [&str; 7] = [
    "x",
    "y",
    "theta",
    "wL*sin(theta)",
    "wL*cos(theta)",
    "wR*sin(theta)",
    "wR*cos(theta)",
];
const CAR_VARS: [&str; 5] = ["x", "y", "theta", "wL", "wR"];
const CAR_DIFF: [&str; 2] = ["wL", "wR"];
const CAR_POINT: [f64; 5] = [1.0, 2.0, 0.3, 0.8, 1.2];

const CRANE_BASIS: [&str; 9] = [
    "x",
    "xdot",
    "theta",
    "thetadot",
    "sin(theta)",
    "cos(theta)",
    "F*cos(theta)",
    "sin(theta)*cos(theta)",
    "thetadot^2*sin(theta)",
];
const CRANE_VARS: [&str; 5] = ["x", "xdot", "theta", "thetadot", "F"];
const CRANE_DIFF: [&str; 1] = ["F"];
const CRANE_POINT: [f64; 5] = [-300.0, -40.0, 0.9, 0.1, 30.0];

const VDP_BASIS: [&str; 4] = ["x1", "x2", "x1^2", "x1^2*x2"];
const VDP_VARS: [&str; 3] = ["x1", "x2", "u1"];
const VDP_DIFF: [&str; 1] = ["u1"];
const VDP_POINT: [f64; 3] = [0.4, -1.1, 0.2];

/// One exmex expression plus where each of its (alphabetically sorted) variables comes from.
struct ExmexFn {
    expr: FlatEx<f64>,
    var_idx: Vec<usize>,
}

impl ExmexFn {
    fn new(expr: FlatEx<f64>, vars: &[&str]) -> Self {
        let var_idx = expr
            .var_names()
            .iter()
            .map(|n| vars.iter().position(|v| v == n).expect("known variable"))
            .collect();
        ExmexFn { expr, var_idx }
    }

    fn eval(&self, vars: &[f64], buf: &mut [f64]) -> f64 {
        let n = self.var_idx.len();
        for (b, &k) in buf[..n].iter_mut().zip(&self.var_idx) {
            *b = vars[k];
        }
        self.expr.eval(&buf[..n]).expect("exmex eval")
    }
}

/// The same lift with exmex: values and partial derivatives (structural zeros skipped, as ours).
struct ExmexLift {
    outputs: Vec<ExmexFn>,
    jac: Vec<Option<ExmexFn>>,
}

impl ExmexLift {
    fn new(basis: &[&str], vars: &[&str], diff: &[&str]) -> Self {
        let mut outputs = Vec::new();
        let mut jac = Vec::new();
        for src in basis {
            let e = exmex::parse::<f64>(src).expect("exmex parse");
            for d in diff {
                jac.push(e.var_names().iter().position(|n| n == d).map(|k| {
                    let de = e.clone().partial(k).expect("exmex partial");
                    ExmexFn::new(de, vars)
                }));
            }
            outputs.push(ExmexFn::new(e, vars));
        }
        ExmexLift { outputs, jac }
    }

    fn eval(&self, vars: &[f64], out: &mut [f64], jac: &mut [f64], buf: &mut [f64]) {
        for (o, f) in out.iter_mut().zip(&self.outputs) {
            *o = f.eval(vars, buf);
        }
        for (d, f) in jac.iter_mut().zip(&self.jac) {
            *d = f.as_ref().map_or(0.0, |f| f.eval(vars, buf));
        }
    }
}

fn bench_lift(
    c: &mut Criterion,
    name: &str,
    basis: &[&str],
    vars: &[&str],
    diff: &[&str],
    x: &[f64],
) {
    let p = Program::compile(basis, vars, diff).expect("compiles");
    let mut out = vec![0.0; p.n_outputs()];
    let mut jac = vec![0.0; p.n_outputs() * p.n_diff()];
    c.bench_function(name, |b| {
        b.iter(|| {
            p.eval_with_jacobian(black_box(x), &mut out, &mut jac);
            black_box((&out, &jac));
        })
    });

    let ex = ExmexLift::new(basis, vars, diff);
    let (mut out2, mut jac2, mut buf) = (
        vec![0.0; out.len()],
        vec![0.0; jac.len()],
        vec![0.0; vars.len()],
    );
    ex.eval(x, &mut out2, &mut jac2, &mut buf);
    p.eval_with_jacobian(x, &mut out, &mut jac);
    for (a, b) in out.iter().chain(&jac).zip(out2.iter().chain(&jac2)) {
        assert!(
            (a - b).abs() <= 1e-12 * (1.0 + a.abs()),
            "exmex disagrees: {a} vs {b}"
        );
    }
    c.bench_function(&format!("{name}_exmex"), |b| {
        b.iter(|| {
            ex.eval(black_box(x), &mut out2, &mut jac2, &mut buf);
            black_box((&out2, &jac2));
        })
    });
}

/// The values of a basis without derivatives.
fn bench_values(c: &mut Criterion, name: &str, basis: &[&str], vars: &[&str], x: &[f64]) {
    let p = Program::compile(basis, vars, &[]).expect("compiles");
    let mut out = vec![0.0; basis.len()];
    c.bench_function(name, |b| {
        b.iter(|| {
            p.eval(black_box(x), &mut out);
            black_box(&out);
        })
    });
}

fn benches(c: &mut Criterion) {
    bench_lift(
        c,
        "lift_car_basis_with_du",
        &CAR_BASIS,
        &CAR_VARS,
        &CAR_DIFF,
        &CAR_POINT,
    );
    bench_lift(
        c,
        "lift_vdp_basis_with_du",
        &VDP_BASIS,
        &VDP_VARS,
        &VDP_DIFF,
        &VDP_POINT,
    );

    bench_lift(
        c,
        "lift_crane_basis_with_du",
        &CRANE_BASIS,
        &CRANE_VARS,
        &CRANE_DIFF,
        &CRANE_POINT,
    );
    bench_values(
        c,
        "lift_crane_basis_values_only",
        &CRANE_BASIS,
        &CRANE_VARS,
        &CRANE_POINT,
    );
    bench_values(
        c,
        "lift_car_basis_values_only",
        &CAR_BASIS,
        &CAR_VARS,
        &CAR_POINT,
    );
    c.bench_function("compile_car_basis_with_du", |b| {
        b.iter(|| Program::compile(black_box(&CAR_BASIS), &CAR_VARS, &CAR_DIFF).expect("compiles"))
    });
}

criterion_group!(expr_benches, benches);
criterion_main!(expr_benches);
