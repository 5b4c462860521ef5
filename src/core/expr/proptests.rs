//! Property tests (proptest, fixed seed, no failure persistence: fully deterministic).

use super::tests::{eval_ast, NAMES, NUMS};
use super::*;
use proptest::prelude::*;
use proptest::test_runner::RngSeed;

fn config() -> ProptestConfig {
    ProptestConfig {
        cases: 512,
        rng_seed: RngSeed::Fixed(0x006B_6E72),
        failure_persistence: None,
        ..ProptestConfig::default()
    }
}

const BINOPS: [BinOp; 9] = [
    BinOp::Add,
    BinOp::Sub,
    BinOp::Mul,
    BinOp::Div,
    BinOp::Pow,
    BinOp::Lt,
    BinOp::Le,
    BinOp::Gt,
    BinOp::Ge,
];

/// Random trees shaped like parser output (a minus on a literal is folded into the literal).
fn arb_ast() -> impl Strategy<Value = Ast> {
    let leaf = prop_oneof![
        prop::sample::select(NUMS.to_vec()).prop_map(Ast::Num),
        (0.0f64..1e6).prop_map(Ast::Num),
        prop::sample::select(NAMES.to_vec()).prop_map(|s| Ast::Var(s.to_string())),
    ];
    leaf.prop_recursive(5, 48, 3, |inner| {
        prop_oneof![
            inner.clone().prop_map(|a| match a {
                Ast::Num(v) => Ast::Num(-v),
                a => Ast::Neg(Box::new(a)),
            }),
            (
                prop::sample::select(BINOPS.to_vec()),
                inner.clone(),
                inner.clone()
            )
                .prop_map(|(op, a, b)| Ast::Bin(op, Box::new(a), Box::new(b))),
            (prop::sample::select(Func1::ALL.to_vec()), inner.clone())
                .prop_map(|(f, a)| Ast::Call1(f, Box::new(a))),
            (
                prop::sample::select(Func2::ALL.to_vec()),
                inner.clone(),
                inner.clone()
            )
                .prop_map(|(f, a, b)| Ast::Call2(f, Box::new(a), Box::new(b))),
            (inner.clone(), inner.clone(), inner).prop_map(|(c, a, b)| Ast::If(
                Box::new(c),
                Box::new(a),
                Box::new(b)
            )),
        ]
    })
}

proptest! {
    #![proptest_config(config())]

    /// Arbitrary (unicode) strings: parse returns Ok or Err, never panics.
    #[test]
    fn parse_never_panics(s in "\\PC*") {
        let _ = parse(&s);
        let _ = parse_with_vars(&s, &["x", "t"]);
    }

    /// Expression-like strings: whatever parses prints back to an equal tree and compiles.
    #[test]
    fn expression_like_strings(s in "[xyt1-9+*/^(),.<>=e é²-]{0,32}|(sin|atan2|if|min|pi|[-+*/^(),x ]){0,12}") {
        if let Ok(ast) = parse(&s) {
            prop_assert_eq!(parse(&ast.to_string()), Ok(ast.clone()));
            let vars = ast.variables();
            let vars: Vec<&str> = vars.iter().map(|v| v.as_str()).collect();
            let _ = Program::from_asts(&[ast], &vars, &vars);
        }
    }

    /// Random trees: Display then parse gives the same tree, the same value, and the compiled
    /// program agrees with the recursive evaluator on the simplified tree.
    #[test]
    fn display_round_trip(ast in arb_ast(), x in -3.0f64..3.0, y in -3.0f64..3.0, z in 0.1f64..3.0) {
        let text = ast.to_string();
        let back = parse(&text);
        prop_assert_eq!(back.as_ref(), Ok(&ast), "{}", text);
        let vals = [x, y, z];
        let a = eval_ast(&ast, &NAMES, &vals);
        let b = back.as_ref().map_or(f64::NAN, |t| eval_ast(t, &NAMES, &vals));
        prop_assert!(a == b || (a.is_nan() && b.is_nan()));
        let p = Program::from_asts(&[ast], &NAMES, &NAMES[..2]).expect("compiles");
        let mut out = [0.0];
        let mut jac = [0.0; 2];
        p.eval_with_jacobian(&vals, &mut out, &mut jac);
        let s = eval_ast(p.ast(0), &NAMES, &vals);
        prop_assert!(
            out[0] == s || (out[0].is_nan() && s.is_nan()) || (out[0] - s).abs() <= 1e-12 * (1.0 + s.abs()),
            "{} vs {}", out[0], s
        );
    }
}
