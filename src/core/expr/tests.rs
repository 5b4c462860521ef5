//! Unit tests (deterministic; the randomised ones use a fixed-seed generator).

use super::*;
use std::f64::consts::PI;

/// SplitMix64: tiny deterministic generator so these tests need no dependency.
pub(super) struct Rng(u64);

impl Rng {
    pub(super) fn new(seed: u64) -> Self {
        Rng(seed)
    }
    pub(super) fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    pub(super) fn below(&mut self, n: usize) -> usize {
        (self.next_u64() % n as u64) as usize
    }
    pub(super) fn uniform(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * ((self.next_u64() >> 11) as f64 / (1u64 << 53) as f64)
    }
}

/// Straightforward recursive reference evaluator.
pub(super) fn eval_ast(ast: &Ast, names: &[&str], vals: &[f64]) -> f64 {
    let e = |a: &Ast| eval_ast(a, names, vals);
    match ast {
        Ast::Num(v) => *v,
        Ast::Var(n) => vals[names.iter().position(|m| m == n).expect("known variable")],
        Ast::Neg(a) => -e(a),
        Ast::Bin(op, a, b) => op.apply(e(a), e(b)),
        Ast::Call1(f, a) => f.apply(e(a)),
        Ast::Call2(f, a, b) => f.apply(e(a), e(b)),
        Ast::If(c, a, b) => {
            if e(c) != 0.0 {
                e(a)
            } else {
                e(b)
            }
        }
    }
}

pub(super) const NUMS: [f64; 10] = [0.0, 1.0, 2.0, 3.25, 0.5, -2.0, 1e-7, 1.5e20, PI, 0.1];
pub(super) const NAMES: [&str; 3] = ["x", "y", "z1"];

/// Random tree shaped like the parser's output (negative literals folded, no `Neg(Num)`).
pub(super) fn random_ast(rng: &mut Rng, depth: usize) -> Ast {
    let leaf = depth == 0 || rng.below(4) == 0;
    if leaf {
        return if rng.below(2) == 0 {
            Ast::Num(NUMS[rng.below(NUMS.len())])
        } else {
            Ast::Var(NAMES[rng.below(NAMES.len())].to_string())
        };
    }
    let kind = rng.below(13);
    let a = Box::new(random_ast(rng, depth - 1));
    match kind {
        0 => match *a {
            Ast::Num(v) => Ast::Num(-v),
            a => Ast::Neg(Box::new(a)),
        },
        1..=9 => {
            let ops = [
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
            // weight arithmetic more than comparisons
            let op = ops[if kind <= 5 { kind - 1 } else { rng.below(9) }];
            Ast::Bin(op, a, Box::new(random_ast(rng, depth - 1)))
        }
        10 => Ast::Call1(Func1::ALL[rng.below(8)], a),
        11 => Ast::Call2(
            Func2::ALL[rng.below(3)],
            a,
            Box::new(random_ast(rng, depth - 1)),
        ),
        _ => {
            let b = Box::new(random_ast(rng, depth - 1));
            Ast::If(a, b, Box::new(random_ast(rng, depth - 1)))
        }
    }
}

fn value(src: &str, names: &[&str], vals: &[f64]) -> f64 {
    let p = compile_one(src, names).unwrap_or_else(|e| panic!("{src}: {e}"));
    let mut out = [0.0];
    p.eval(vals, &mut out);
    out[0]
}

fn close(a: f64, b: f64, tol: f64) -> bool {
    (a - b).abs() <= tol * (1.0 + a.abs().max(b.abs())) || (a.is_nan() && b.is_nan()) || a == b
}

// ---------------------------------------------------------------------------------------------
// Parsing and printing

#[test]
fn parses_numbers() {
    for (src, v) in [
        ("1", 1.0),
        ("1.5", 1.5),
        (".5", 0.5),
        ("1e-3", 1e-3),
        ("2.5E+4", 2.5e4),
        ("3.", 3.0),
        ("pi", PI),
        ("-2", -2.0),
        ("- 2", -2.0),
        ("+2", 2.0),
        ("--2", 2.0),
    ] {
        assert_eq!(parse(src), Ok(Ast::Num(v)), "{src}");
    }
}

#[test]
fn display_round_trip_hand_cases() {
    let cases = [
        ("x + y*z1", "x + y*z1"),
        ("(x + y)*z1", "(x + y)*z1"),
        ("x - (y - z1)", "x - (y - z1)"),
        ("(x - y) - z1", "x - y - z1"),
        ("x/(y/z1)", "x/(y/z1)"),
        ("x/y/z1", "x/y/z1"),
        ("-x^2", "-x^2"),
        ("(-x)^2", "(-x)^2"),
        ("2^3^2", "2^3^2"),
        ("(2^3)^2", "(2^3)^2"),
        ("2^-1", "2^-1"),
        ("x^-y^2", "x^-y^2"),
        ("(-2)^x", "(-2)^x"),
        ("x*-2", "x*-2"),
        ("x - -2", "x - -2"),
        ("-x*y", "-x*y"),
        ("-(x*y)", "-(x*y)"),
        ("--x", "--x"),
        ("a < b + 1", "a < b + 1"),
        ("(a < b) < c", "(a < b) < c"),
        ("a < (b < c)", "a < (b < c)"),
        ("(a < b) + 1", "(a < b) + 1"),
        ("if(t < 5, 1, 2)", "if(t < 5, 1, 2)"),
        ("atan2(y, x)", "atan2(y, x)"),
        ("min(a,max(b,c))", "min(a, max(b, c))"),
        ("sin(x)^2 + cos(x)^2", "sin(x)^2 + cos(x)^2"),
        ("2*pi*x", "2*pi*x"),
        ("1e-7*x", "1e-7*x"),
        ("1.5e20 + x", "1.5e20 + x"),
        ("0.1+x", "0.1 + x"),
        ("1e999", "1e999"),
        ("wL*sin(theta)", "wL*sin(theta)"),
        (
            "u1*cos(x3)/(6.5 + 0.5*sin(x3)^2)",
            "u1*cos(x3)/(6.5 + 0.5*sin(x3)^2)",
        ),
    ];
    for (src, printed) in cases {
        let ast = parse(src).unwrap_or_else(|e| panic!("{src}: {e}"));
        assert_eq!(ast.to_string(), printed, "{src}");
        assert_eq!(parse(printed), Ok(ast), "{src}");
    }
}

#[test]
fn display_round_trip_random_trees() {
    let mut rng = Rng::new(0x5EED);
    let vals = [0.7, -1.3, 2.1];
    for _ in 0..3000 {
        let ast = random_ast(&mut rng, 5);
        let text = ast.to_string();
        let back = parse(&text).unwrap_or_else(|e| panic!("{text}: {e}"));
        assert_eq!(back, ast, "{text}");
        let (a, b) = (
            eval_ast(&ast, &NAMES, &vals),
            eval_ast(&back, &NAMES, &vals),
        );
        assert!(a == b || (a.is_nan() && b.is_nan()), "{text}");
    }
}

#[test]
fn variables_in_first_appearance_order() {
    let ast = parse("u1*cos(x3) + x1 - x3*t + u1").unwrap();
    assert_eq!(ast.variables(), ["u1", "x3", "x1", "t"]);
    assert!(parse("2*pi").unwrap().variables().is_empty());
}

#[test]
fn rejects_bad_input_with_positions() {
    fn parse_err(src: &str) -> (usize, String) {
        match parse(src) {
            Ok(a) => panic!("{src:?} parsed as {a}"),
            Err(e) => (e.pos().unwrap_or(usize::MAX), e.to_string()),
        }
    }
    let cases: [(&str, usize, &str); 14] = [
        (
            "x1 +",
            4,
            "at column 5: expected operand, found end of input",
        ),
        ("(x1", 3, "at column 4: expected ')', found end of input"),
        (
            "x1 ) ",
            3,
            "at column 4: expected operator or end of input, found ')'",
        ),
        (
            "sin()",
            0,
            "at column 1: function 'sin' takes 1 argument, found 0",
        ),
        ("foo(x1)", 0, "at column 1: unknown function 'foo'"),
        (
            "atan2(1)",
            0,
            "at column 1: function 'atan2' takes 2 arguments, found 1",
        ),
        (
            "3 $ 4",
            2,
            "at column 3: expected operator or end of input, found '$'",
        ),
        (
            "1..2",
            2,
            "at column 3: expected operator or end of input, found '.2'",
        ),
        ("", 0, "at column 1: expected operand, found end of input"),
        ("a < b < c", 6, "at column 7: expected end of comparison"),
        ("x1 + * 3", 5, "at column 6: expected operand, found '*'"),
        (
            "if(x, 1)",
            0,
            "at column 1: function 'if' takes 3 arguments, found 2",
        ),
        (
            "sin x",
            4,
            "at column 5: expected '(' after function name 'sin', found 'x'",
        ),
        (
            "max(1, 2",
            8,
            "at column 9: expected ',' or ')', found end of input",
        ),
    ];
    for (src, pos, msg) in cases {
        let (p, m) = parse_err(src);
        assert_eq!(p, pos, "{src:?}: {m}");
        assert!(
            m.starts_with(msg),
            "{src:?}: {m:?} does not start with {msg:?}"
        );
    }
    // characters, not bytes: 'é' is two bytes but one column
    assert_eq!(parse_err("é + ").0, 0);
    assert_eq!(parse_err("(x + é)").0, 5);
    assert_eq!(parse_err("x²").0, 1);
}

#[test]
fn unknown_variable_position_and_message() {
    let e = parse_with_vars("x1 + z", &["x1", "x2", "u1", "t"]).unwrap_err();
    assert_eq!(e.pos(), Some(5));
    assert_eq!(
        e.to_string(),
        "at column 6: unknown variable 'z' (known: x1, x2, u1, t)"
    );
    let e = Program::compile(&["x1", "x1 + * 3"], &["x1"], &[]).unwrap_err();
    assert_eq!(
        e.to_string(),
        "expression 1 \"x1 + * 3\": at column 6: expected operand, found '*'"
    );
    assert!(matches!(e, ExprError::InExpression { index: 1, .. }));
    let e = Program::compile(&["x1", "2*q"], &["x1"], &[]).unwrap_err();
    assert_eq!(e.pos(), Some(2));
    assert!(matches!(e.root(), ExprError::UnknownVariable { name, .. } if name == "q"));
    let e = Program::from_asts(&[parse("q").unwrap()], &["x1"], &[]).unwrap_err();
    assert!(matches!(
        e.root(),
        ExprError::UnknownVariable { pos: 0, .. }
    ));
}

#[test]
fn bad_variable_lists() {
    for (vars, diff) in [
        (&["x", "x"][..], &[][..]),
        (&["x"][..], &["y"][..]),
        (&["x", "y"][..], &["y", "y"][..]),
    ] {
        let e = Program::compile(&["x"], vars, diff).unwrap_err();
        assert!(matches!(e, ExprError::BadVariableList { .. }), "{e}");
    }
}

#[test]
fn nesting_and_stack_limits() {
    let deep = format!("{}x{}", "(".repeat(10_000), ")".repeat(10_000));
    assert!(matches!(parse(&deep), Err(ExprError::TooNested { .. })));
    let negs = format!("{}x", "-".repeat(100_000));
    assert!(matches!(parse(&negs), Err(ExprError::TooNested { .. })));
    let pows = vec!["x"; 50_000].join("^");
    assert!(matches!(parse(&pows), Err(ExprError::TooNested { .. })));
    let sum = vec!["x"; 50_000].join("+");
    assert!(matches!(parse(&sum), Err(ExprError::TooNested { .. })));
    // a long left-assoc sum inside the limit is fine and needs only 2 stack slots
    let sum = vec!["x"; 100].join(" + ");
    assert_eq!(value(&sum, &["x"], &[1.5]), 150.0);
    // a right-nested sum needs one stack slot per level
    let right = format!("{}x{}", "x + (".repeat(70), ")".repeat(70));
    let e = compile_one(&right, &["x"]).unwrap_err();
    assert!(
        matches!(e.root(), ExprError::TooDeep { max: MAX_STACK }),
        "{e}"
    );
}

#[test]
fn garbage_never_panics() {
    let alphabet: Vec<char> = "x1y_+-*/^()<>=,.eE 0123456789 sinatn2fmaxpi$é²\u{1F600}\t\n"
        .chars()
        .collect();
    let mut rng = Rng::new(7);
    for _ in 0..20_000 {
        let len = rng.below(24);
        let s: String = (0..len)
            .map(|_| alphabet[rng.below(alphabet.len())])
            .collect();
        if let Ok(ast) = parse(&s) {
            // whatever parses must print and reparse to the same tree
            assert_eq!(parse(&ast.to_string()).as_ref(), Ok(&ast), "{s:?}");
            let _ = Program::from_asts(
                std::slice::from_ref(&ast),
                &ast.variables()
                    .iter()
                    .map(|s| s.as_str())
                    .collect::<Vec<_>>(),
                &[],
            );
        }
    }
}

// ---------------------------------------------------------------------------------------------
// Semantics

#[test]
fn precedence_and_associativity_values() {
    let none: [&str; 0] = [];
    for (src, v) in [
        ("-2^2", -4.0),
        ("2^3^2", 512.0),
        ("(2^3)^2", 64.0),
        ("1 - 2 - 3", -4.0),
        ("8/4/2", 1.0),
        ("2^-1", 0.5),
        ("-2*3", -6.0),
        ("2*-3", -6.0),
        ("1 + 2*3", 7.0),
        ("1 < 2", 1.0),
        ("2 <= 1", 0.0),
        ("1 + 1 > 1", 1.0),
        ("3 >= 3", 1.0),
        ("(1 < 2) + (3 > 4)", 1.0),
        ("min(3, -1) + max(2, 5)", 4.0),
        ("abs(-3)", 3.0),
        ("sqrt(16)", 4.0),
        ("exp(0) + log(1)", 1.0),
        ("atan2(1, 1)*4", PI),
        ("tanh(0) + tan(0)", 0.0),
    ] {
        assert!(close(value(src, &none, &[]), v, 1e-15), "{src}");
    }
    let f = compile_one("if(t < 5, 1, 2)", &["t"]).unwrap();
    let mut out = [0.0];
    f.eval(&[4.0], &mut out);
    assert_eq!(out[0], 1.0);
    f.eval(&[5.0], &mut out);
    assert_eq!(out[0], 2.0);
    assert_eq!(
        value("x^2 + x^3 + x^0.5 + x^-2 + x^1.5", &["x"], &[4.0]),
        16.0 + 64.0 + 2.0 + 0.0625 + 8.0
    );
}

#[test]
fn eval_matches_recursive_evaluator() {
    let mut rng = Rng::new(42);
    let (mut compared, mut differing) = (0, 0);
    for _ in 0..2000 {
        let asts: Vec<Ast> = (0..3).map(|_| random_ast(&mut rng, 5)).collect();
        let p = Program::from_asts(&asts, &NAMES, &[]).expect("compiles");
        let mut out = [0.0; 3];
        for _ in 0..5 {
            let vals = [
                rng.uniform(-3.0, 3.0),
                rng.uniform(-3.0, 3.0),
                rng.uniform(0.1, 3.0),
            ];
            p.eval(&vals, &mut out);
            for (i, (ast, o)) in asts.iter().zip(&out).enumerate() {
                // the tape must reproduce the (simplified) tree it was compiled from
                let s = eval_ast(p.ast(i), &NAMES, &vals);
                assert!(close(*o, s, 1e-12), "{}: {o} vs {s} at {vals:?}", p.ast(i));
                // and simplification must not change finite values, up to rounding and the
                // sign of zero (`0/x = 0` loses it, which e.g. atan2 can see)
                let r = eval_ast(ast, &NAMES, &vals);
                if r.is_finite() && r.abs() < 1e12 {
                    compared += 1;
                    if !close(*o, r, 1e-9) {
                        differing += 1;
                    }
                }
            }
        }
    }
    assert!(
        differing * 200 < compared,
        "{differing} of {compared} differ"
    );
    assert!(compared > 10_000, "{compared}");
}

#[test]
fn fast_paths_and_sparsity() {
    let basis = [
        "x",
        "y",
        "theta",
        "wL*sin(theta)",
        "wL*cos(theta)",
        "wR*sin(theta)",
        "wR*cos(theta)",
        "1*y + 0",
        "3",
    ];
    let p = Program::compile(&basis, &["x", "y", "theta", "wL", "wR"], &["wL", "wR"]).unwrap();
    assert_eq!((p.n_outputs(), p.n_vars(), p.n_diff()), (9, 5, 2));
    assert_eq!(p.sources()[3], "wL*sin(theta)");
    let vars: Vec<Option<usize>> = (0..9).map(|i| p.output_is_variable(i)).collect();
    assert_eq!(
        vars,
        [
            Some(0),
            Some(1),
            Some(2),
            None,
            None,
            None,
            None,
            Some(1),
            None
        ]
    );
    let zero: Vec<[bool; 2]> = (0..9)
        .map(|i| [p.jacobian_is_zero(i, 0), p.jacobian_is_zero(i, 1)])
        .collect();
    let t = [true, true];
    assert_eq!(
        zero,
        [
            t,
            t,
            t,
            [false, true],
            [false, true],
            [true, false],
            [true, false],
            t,
            t
        ]
    );
    let v = [1.0, 2.0, 0.3, 4.0, 5.0];
    let (mut out, mut jac) = ([0.0; 9], [f64::NAN; 18]);
    p.eval_with_jacobian(&v, &mut out, &mut jac);
    let (s, c) = (0.3f64.sin(), 0.3f64.cos());
    assert_eq!(
        out,
        [1.0, 2.0, 0.3, 4.0 * s, 4.0 * c, 5.0 * s, 5.0 * c, 2.0, 3.0]
    );
    assert_eq!(
        jac,
        [0., 0., 0., 0., 0., 0., s, 0., c, 0., 0., s, 0., c, 0., 0., 0., 0.]
    );
}

#[test]
fn program_is_send_sync_clone() {
    fn check<T: Send + Sync + Clone + 'static>() {}
    check::<Program>();
    check::<Ast>();
    fn err<T: std::error::Error + Send + Sync + 'static>() {}
    err::<ExprError>();
}

// ---------------------------------------------------------------------------------------------
// Simplification and derivatives

#[test]
fn simplification_rules() {
    for (src, simplified) in [
        ("x*0", "0"),
        ("0*x", "0"),
        ("x*1", "x"),
        ("1*x", "x"),
        ("x + 0", "x"),
        ("0 + x", "x"),
        ("x - 0", "x"),
        ("0 - x", "-x"),
        ("0/x", "0"),
        ("x/1", "x"),
        ("x^1", "x"),
        ("x^0", "1"),
        ("-(-x)", "x"),
        ("2*3 + x", "6 + x"),
        ("2*(3*x)", "6*x"),
        ("x*2", "2*x"),
        ("if(1, x, y)", "x"),
        ("if(0 < -1, x, y)", "y"),
        ("if(z1, x, x)", "x"),
        ("x + -y", "x - y"),
        ("x - -y", "x + y"),
        ("sin(0) + cos(0)*x", "x"),
        ("log(-1) + x", "log(-1) + x"),
        ("1/0", "1/0"),
    ] {
        let s = parse(src).unwrap().simplify();
        assert_eq!(s.to_string(), simplified, "{src}");
    }
    assert!(parse("x*0 + sin(0)").unwrap().is_zero());
    assert!(!parse("x").unwrap().is_zero());
}

#[test]
fn symbolic_derivative_forms() {
    for (src, var, d) in [
        ("wL*sin(theta)", "wL", "sin(theta)"),
        ("wL*sin(theta)", "wR", "0"),
        ("x^2", "x", "2*x"),
        ("3*x^2", "x", "6*x"),
        ("-x1 + (1 - x1^2)*x2 + u1", "u1", "1"),
        ("x1^2*x2", "u1", "0"),
        ("x1^2*x2", "x2", "x1^2"),
        ("if(t < 5, 2*t, 3)", "t", "if(t < 5, 2, 0)"),
        ("t < 5", "t", "0"),
        ("exp(x)", "x", "exp(x)"),
        ("log(x)", "x", "1/x"),
    ] {
        let got = parse(src).unwrap().derivative(var);
        assert_eq!(got.to_string(), d, "d/d{var} {src}");
    }
}

#[test]
fn derivatives_match_finite_differences() {
    let names = ["x1", "x2", "x3", "u1", "theta", "wL"];
    let exprs = [
        "wL*sin(theta)",
        "wL*cos(theta)",
        "-x1 + (1 - x1^2)*x2 + u1",
        "u1*cos(x3)/(6.5 + 0.5*sin(x3)^2)",
        "atan2(x2, x1)",
        "atan2(x1*u1, 1 + x2^2)",
        "if(x1 < 0.3, x2^3, sin(x2*u1))",
        "x1^2*x2",
        "sqrt(1 + x1^2) + log(2 + cos(x2))",
        "tanh(x1*x2) + tan(0.3*x3)",
        "exp(-x1^2/2)/sqrt(2*pi)",
        "abs(x1 - x2) + min(x1, u1) + max(x2, x3)",
        "(2 + x1^2)^(0.5 + x2^2)",
        "2^x1 + x1^-2 + x2^3.5",
        "x1/x2 - x3/(1 + u1^2)",
        "-(x1*x2)^2 + (x1 >= x2)*x3",
    ];
    let mut rng = Rng::new(99);
    for src in exprs {
        let p = Program::compile(&[src], &names, &names).unwrap_or_else(|e| panic!("{e}"));
        let mut checked = 0;
        for _ in 0..200 {
            let mut v: Vec<f64> = (0..names.len()).map(|_| rng.uniform(-2.0, 2.0)).collect();
            v[1] = v[1].abs() + 0.2; // keep x2 away from 0 (divisions, powers)
            let (mut out, mut jac) = ([0.0], vec![0.0; names.len()]);
            p.eval_with_jacobian(&v, &mut out, &mut jac);
            for (j, dj) in jac.iter().enumerate() {
                let f = |h: f64| {
                    let mut w = v.clone();
                    w[j] += h;
                    let mut o = [0.0];
                    p.eval(&w, &mut o);
                    o[0]
                };
                let h = 1e-5 * (1.0 + v[j].abs());
                let fd = (f(h) - f(-h)) / (2.0 * h);
                let fd2 = (f(2.0 * h) - f(-2.0 * h)) / (4.0 * h);
                if !fd.is_finite() || (fd - fd2).abs() > 1e-6 * (1.0 + fd.abs()) {
                    continue; // near a kink or jump of if/abs/min/max: not smooth here
                }
                checked += 1;
                assert!(
                    (dj - fd).abs() <= 1e-6 * (1.0 + fd.abs()),
                    "d/d{} {src} at {v:?}: {dj} vs {fd}",
                    names[j]
                );
            }
        }
        assert!(checked > 500, "{src}: only {checked} points checked");
    }
}
