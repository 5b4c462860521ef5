//! Expression trees: printing, simplification and symbolic differentiation.

use std::f64::consts::PI;
use std::fmt;

/// Names of all built-in functions (reserved words, together with `pi`).
pub(crate) const FUNCTION_NAMES: [&str; 12] = [
    "sin", "cos", "tan", "exp", "log", "sqrt", "abs", "tanh", "atan2", "min", "max", "if",
];

/// Binary operators, including comparisons (which yield `1.0` or `0.0`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum BinOp {
    /// `a + b`
    Add,
    /// `a - b`
    Sub,
    /// `a * b`
    Mul,
    /// `a / b`
    Div,
    /// `a ^ b` (right-associative)
    Pow,
    /// `a < b`
    Lt,
    /// `a <= b`
    Le,
    /// `a > b`
    Gt,
    /// `a >= b`
    Ge,
}

impl BinOp {
    /// Applies the operator to two numbers.
    #[inline]
    pub fn apply(self, a: f64, b: f64) -> f64 {
        match self {
            BinOp::Add => a + b,
            BinOp::Sub => a - b,
            BinOp::Mul => a * b,
            BinOp::Div => a / b,
            BinOp::Pow => a.powf(b),
            BinOp::Lt => b2f(a < b),
            BinOp::Le => b2f(a <= b),
            BinOp::Gt => b2f(a > b),
            BinOp::Ge => b2f(a >= b),
        }
    }

    fn symbol(self) -> &'static str {
        match self {
            BinOp::Add => "+",
            BinOp::Sub => "-",
            BinOp::Mul => "*",
            BinOp::Div => "/",
            BinOp::Pow => "^",
            BinOp::Lt => "<",
            BinOp::Le => "<=",
            BinOp::Gt => ">",
            BinOp::Ge => ">=",
        }
    }

    /// Printing precedence: comparisons 1, additive 2, multiplicative 3, power 5.
    fn prec(self) -> u8 {
        match self {
            BinOp::Lt | BinOp::Le | BinOp::Gt | BinOp::Ge => 1,
            BinOp::Add | BinOp::Sub => 2,
            BinOp::Mul | BinOp::Div => 3,
            BinOp::Pow => 5,
        }
    }

    fn is_comparison(self) -> bool {
        self.prec() == 1
    }
}

#[inline]
pub(crate) fn b2f(b: bool) -> f64 {
    if b {
        1.0
    } else {
        0.0
    }
}

/// One-argument functions.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Func1 {
    /// `sin`
    Sin,
    /// `cos`
    Cos,
    /// `tan`
    Tan,
    /// `exp`
    Exp,
    /// natural logarithm `log`
    Log,
    /// `sqrt`
    Sqrt,
    /// `abs`
    Abs,
    /// `tanh`
    Tanh,
}

impl Func1 {
    /// All one-argument functions.
    pub const ALL: [Func1; 8] = [
        Func1::Sin,
        Func1::Cos,
        Func1::Tan,
        Func1::Exp,
        Func1::Log,
        Func1::Sqrt,
        Func1::Abs,
        Func1::Tanh,
    ];

    /// The function's name in the language.
    pub fn name(self) -> &'static str {
        match self {
            Func1::Sin => "sin",
            Func1::Cos => "cos",
            Func1::Tan => "tan",
            Func1::Exp => "exp",
            Func1::Log => "log",
            Func1::Sqrt => "sqrt",
            Func1::Abs => "abs",
            Func1::Tanh => "tanh",
        }
    }

    /// Applies the function. The trigonometric ones are the `libm` crate's (musl's, within 1 ulp
    /// like the C library's, and twice as fast here: ARCHITECTURE.md "Trigonometry").
    #[inline]
    pub fn apply(self, x: f64) -> f64 {
        match self {
            Func1::Sin => libm::sin(x),
            Func1::Cos => libm::cos(x),
            Func1::Tan => libm::tan(x),
            Func1::Exp => x.exp(),
            Func1::Log => x.ln(),
            Func1::Sqrt => x.sqrt(),
            Func1::Abs => x.abs(),
            Func1::Tanh => x.tanh(),
        }
    }

    /// `(Sin.apply(x), Cos.apply(x))` bit for bit, with one argument reduction (libm's
    /// `sincos`: the same reduction and kernels as its `sin` and `cos`).
    #[inline]
    pub fn sin_cos(x: f64) -> (f64, f64) {
        libm::sincos(x)
    }
}

/// Two-argument functions.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Func2 {
    /// `atan2(y, x)`
    Atan2,
    /// `min(a, b)`
    Min,
    /// `max(a, b)`
    Max,
}

impl Func2 {
    /// All two-argument functions.
    pub const ALL: [Func2; 3] = [Func2::Atan2, Func2::Min, Func2::Max];

    /// The function's name in the language.
    pub fn name(self) -> &'static str {
        match self {
            Func2::Atan2 => "atan2",
            Func2::Min => "min",
            Func2::Max => "max",
        }
    }

    /// Applies the function.
    #[inline]
    pub fn apply(self, a: f64, b: f64) -> f64 {
        match self {
            Func2::Atan2 => a.atan2(b),
            Func2::Min => a.min(b),
            Func2::Max => a.max(b),
        }
    }
}

/// Parsed expression tree (owned).
///
/// `Display` prints it back in a form that parses to an equal tree, with minimal but correct
/// parentheses, numbers in shortest round-trip form (`2`, `0.5`, `1e-7`, `pi` for π,
/// `1e999` for +∞). The parser folds a unary minus applied to a number literal into a negative
/// [`Ast::Num`], so `-2` is `Num(-2.0)` while `-x` is `Neg(Var("x"))`.
#[derive(Clone, Debug, PartialEq)]
pub enum Ast {
    /// Number literal (also `pi`).
    Num(f64),
    /// Variable reference.
    Var(String),
    /// Unary minus.
    Neg(Box<Ast>),
    /// Binary operator or comparison.
    Bin(BinOp, Box<Ast>, Box<Ast>),
    /// One-argument function call.
    Call1(Func1, Box<Ast>),
    /// Two-argument function call.
    Call2(Func2, Box<Ast>, Box<Ast>),
    /// `if(cond, then, else)`.
    If(Box<Ast>, Box<Ast>, Box<Ast>),
}

// ---------------------------------------------------------------------------------------------
// Display

/// Printing precedence of a node: how tightly it binds. Atoms are 6; a power is 5; unary minus
/// (and negative number literals) 4; `* /` 3; `+ -` 2; comparisons 1.
fn prec(a: &Ast) -> u8 {
    match a {
        Ast::Num(v) if v.is_sign_negative() && !v.is_nan() => 4,
        Ast::Num(_) | Ast::Var(_) | Ast::Call1(..) | Ast::Call2(..) | Ast::If(..) => 6,
        Ast::Neg(_) => 4,
        Ast::Bin(op, ..) => op.prec(),
    }
}

fn fmt_num(v: f64, f: &mut fmt::Formatter<'_>) -> fmt::Result {
    if v == PI {
        f.write_str("pi")
    } else if v == -PI {
        f.write_str("-pi")
    } else if v.is_nan() {
        // Not representable as a literal; evaluates to NaN (does not reparse to an equal tree).
        f.write_str("(0/0)")
    } else if v.is_infinite() {
        f.write_str(if v > 0.0 { "1e999" } else { "-1e999" })
    } else {
        let s = format!("{v:?}");
        f.write_str(s.strip_suffix(".0").unwrap_or(&s))
    }
}

/// Writes `a`, wrapped in parentheses if its precedence is below `min`.
fn fmt_child(a: &Ast, min: u8, f: &mut fmt::Formatter<'_>) -> fmt::Result {
    if prec(a) < min {
        write!(f, "({a})")
    } else {
        write!(f, "{a}")
    }
}

impl fmt::Display for Ast {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Ast::Num(v) => fmt_num(*v, f),
            Ast::Var(name) => f.write_str(name),
            Ast::Neg(a) => {
                // (`Neg(Num(_))` is never built by the parser or the simplifier: it would
                // reparse as a negative literal.)
                f.write_str("-")?;
                fmt_child(a, 4, f)
            }
            Ast::Bin(op, a, b) => {
                let p = op.prec();
                let (lmin, rmin) = match op {
                    // right-associative; base must be an atom, exponent a unary operand
                    BinOp::Pow => (6, 4),
                    // non-associative
                    _ if op.is_comparison() => (2, 2),
                    // left-associative
                    _ => (p, p + 1),
                };
                fmt_child(a, lmin, f)?;
                if p == 5 {
                    f.write_str("^")?;
                } else if p == 3 {
                    f.write_str(op.symbol())?;
                } else {
                    write!(f, " {} ", op.symbol())?;
                }
                fmt_child(b, rmin, f)
            }
            Ast::Call1(func, a) => write!(f, "{}({a})", func.name()),
            Ast::Call2(func, a, b) => write!(f, "{}({a}, {b})", func.name()),
            Ast::If(c, a, b) => write!(f, "if({c}, {a}, {b})"),
        }
    }
}

// ---------------------------------------------------------------------------------------------
// Smart constructors: build already-simplified nodes.

fn num(v: f64) -> Ast {
    Ast::Num(v)
}

fn as_num(a: &Ast) -> Option<f64> {
    match a {
        Ast::Num(v) => Some(*v),
        _ => None,
    }
}

fn is_num(a: &Ast, v: f64) -> bool {
    as_num(a) == Some(v)
}

/// Keeps a folded constant only if it is finite (so it stays printable and exact-ish).
fn fold(v: f64) -> Option<Ast> {
    v.is_finite().then_some(Ast::Num(v))
}

pub(crate) fn mk_neg(a: Ast) -> Ast {
    match a {
        Ast::Num(v) => Ast::Num(-v),
        Ast::Neg(inner) => *inner,
        Ast::Bin(BinOp::Mul, l, r) => match *l {
            Ast::Num(c) => mk_bin(BinOp::Mul, Ast::Num(-c), *r),
            l => Ast::Neg(Box::new(bin(BinOp::Mul, l, *r))),
        },
        a => Ast::Neg(Box::new(a)),
    }
}

/// `a op b`, simplified: constants folded, identities applied, negations moved out (one rule
/// set per operator below).
pub(crate) fn mk_bin(op: BinOp, a: Ast, b: Ast) -> Ast {
    if let (Some(x), Some(y)) = (as_num(&a), as_num(&b)) {
        if let Some(c) = fold(op.apply(x, y)) {
            return c;
        }
    }
    match op {
        BinOp::Add => mk_add(a, b),
        BinOp::Sub => mk_sub(a, b),
        BinOp::Mul => mk_mul(a, b),
        BinOp::Div => mk_div(a, b),
        BinOp::Pow => mk_pow(a, b),
        BinOp::Lt | BinOp::Le | BinOp::Gt | BinOp::Ge => bin(op, a, b),
    }
}

fn mk_add(a: Ast, b: Ast) -> Ast {
    if is_num(&a, 0.0) {
        return b;
    }
    if is_num(&b, 0.0) {
        return a;
    }
    if let Ast::Neg(nb) = b {
        return mk_bin(BinOp::Sub, a, *nb);
    }
    if let Ast::Num(v) = b {
        if v < 0.0 {
            return mk_bin(BinOp::Sub, a, Ast::Num(-v));
        }
    }
    if let Ast::Neg(na) = a {
        return mk_bin(BinOp::Sub, b, *na);
    }
    bin(BinOp::Add, a, b)
}

fn mk_sub(a: Ast, b: Ast) -> Ast {
    if is_num(&b, 0.0) {
        return a;
    }
    if is_num(&a, 0.0) {
        return mk_neg(b);
    }
    if a == b {
        return num(0.0);
    }
    if let Ast::Neg(nb) = b {
        return mk_bin(BinOp::Add, a, *nb);
    }
    if let Ast::Num(v) = b {
        if v < 0.0 {
            return mk_bin(BinOp::Add, a, Ast::Num(-v));
        }
    }
    bin(BinOp::Sub, a, b)
}

fn mk_mul(a: Ast, b: Ast) -> Ast {
    if is_num(&a, 0.0) || is_num(&b, 0.0) {
        return num(0.0);
    }
    if is_num(&a, 1.0) {
        return b;
    }
    if is_num(&b, 1.0) {
        return a;
    }
    if is_num(&a, -1.0) {
        return mk_neg(b);
    }
    if is_num(&b, -1.0) {
        return mk_neg(a);
    }
    // constants to the left (multiplication is commutative in IEEE arithmetic)
    if as_num(&b).is_some() && as_num(&a).is_none() {
        return mk_bin(BinOp::Mul, b, a);
    }
    if let Some(c) = as_num(&a) {
        // c1 * (c2 * x) = (c1*c2) * x
        if let Ast::Bin(BinOp::Mul, l, r) = &b {
            if let Some(c2) = as_num(l) {
                if let Some(c12) = fold(c * c2) {
                    return mk_bin(BinOp::Mul, c12, (**r).clone());
                }
            }
        }
        if let Ast::Neg(nb) = b {
            return mk_bin(BinOp::Mul, num(-c), *nb);
        }
    }
    match (a, b) {
        (Ast::Neg(na), Ast::Neg(nb)) => mk_bin(BinOp::Mul, *na, *nb),
        (Ast::Neg(na), b) => mk_neg(mk_bin(BinOp::Mul, *na, b)),
        (a, Ast::Neg(nb)) => mk_neg(mk_bin(BinOp::Mul, a, *nb)),
        (a, b) => bin(BinOp::Mul, a, b),
    }
}

fn mk_div(a: Ast, b: Ast) -> Ast {
    if is_num(&a, 0.0) {
        return num(0.0);
    }
    if is_num(&b, 1.0) {
        return a;
    }
    if is_num(&b, -1.0) {
        return mk_neg(a);
    }
    match (a, b) {
        (Ast::Neg(na), b) => mk_neg(mk_bin(BinOp::Div, *na, b)),
        (a, b) => bin(BinOp::Div, a, b),
    }
}

fn mk_pow(a: Ast, b: Ast) -> Ast {
    if is_num(&b, 1.0) {
        return a;
    }
    if is_num(&b, 0.0) || is_num(&a, 1.0) {
        return num(1.0);
    }
    // (x^c1)^c2 = x^(c1*c2) is only valid for integer c1 or x >= 0: not done.
    bin(BinOp::Pow, a, b)
}

fn bin(op: BinOp, a: Ast, b: Ast) -> Ast {
    Ast::Bin(op, Box::new(a), Box::new(b))
}

pub(crate) fn mk_call1(func: Func1, a: Ast) -> Ast {
    if let Some(c) = as_num(&a).and_then(|x| fold(func.apply(x))) {
        return c;
    }
    match (func, a) {
        (Func1::Abs, Ast::Neg(x)) => mk_call1(Func1::Abs, *x),
        (Func1::Abs, a @ Ast::Call1(Func1::Abs, _)) => a,
        (func, a) => Ast::Call1(func, Box::new(a)),
    }
}

pub(crate) fn mk_call2(func: Func2, a: Ast, b: Ast) -> Ast {
    if let (Some(x), Some(y)) = (as_num(&a), as_num(&b)) {
        if let Some(c) = fold(func.apply(x, y)) {
            return c;
        }
    }
    if func != Func2::Atan2 && a == b {
        return a;
    }
    Ast::Call2(func, Box::new(a), Box::new(b))
}

pub(crate) fn mk_if(c: Ast, a: Ast, b: Ast) -> Ast {
    if let Some(cv) = as_num(&c) {
        return if cv != 0.0 { a } else { b };
    }
    if a == b {
        return a;
    }
    Ast::If(Box::new(c), Box::new(a), Box::new(b))
}

// ---------------------------------------------------------------------------------------------
// Queries, simplification, differentiation

impl Ast {
    /// Names of the variables used, in first-appearance (left-to-right) order, without repeats.
    pub fn variables(&self) -> Vec<String> {
        let mut out: Vec<String> = Vec::new();
        self.visit_vars(&mut |name| {
            if !out.iter().any(|n| n == name) {
                out.push(name.to_string());
            }
        });
        out
    }

    pub(crate) fn visit_vars(&self, f: &mut impl FnMut(&str)) {
        match self {
            Ast::Num(_) => {}
            Ast::Var(name) => f(name),
            Ast::Neg(a) | Ast::Call1(_, a) => a.visit_vars(f),
            Ast::Bin(_, a, b) | Ast::Call2(_, a, b) => {
                a.visit_vars(f);
                b.visit_vars(f);
            }
            Ast::If(c, a, b) => {
                c.visit_vars(f);
                a.visit_vars(f);
                b.visit_vars(f);
            }
        }
    }

    /// Simplified copy: constant folding (only to finite values), neutral/absorbing elements
    /// (`x+0`, `x*1`, `x*0 = 0`, `0/x = 0`, `x^1`, `x^0 = 1`), double negation, `if` with a
    /// constant condition or equal branches, and a few sign normalisations.
    ///
    /// Like most symbolic simplifiers this treats `0*x` as `0` even where `x` could be ∞ or NaN.
    pub fn simplify(&self) -> Ast {
        match self {
            Ast::Num(v) => Ast::Num(*v),
            Ast::Var(n) => Ast::Var(n.clone()),
            Ast::Neg(a) => mk_neg(a.simplify()),
            Ast::Bin(op, a, b) => mk_bin(*op, a.simplify(), b.simplify()),
            Ast::Call1(f, a) => mk_call1(*f, a.simplify()),
            Ast::Call2(f, a, b) => mk_call2(*f, a.simplify(), b.simplify()),
            Ast::If(c, a, b) => mk_if(c.simplify(), a.simplify(), b.simplify()),
        }
    }

    /// True if the tree is the constant 0 after simplification.
    pub fn is_zero(&self) -> bool {
        matches!(self.simplify(), Ast::Num(v) if v == 0.0)
    }

    /// Symbolic partial derivative with respect to the variable `name`, simplified.
    ///
    /// Non-differentiable points follow the usual conventions: `abs'(0) = 0`,
    /// `min`/`max` take the derivative of the selected argument (the first one on ties),
    /// comparisons have derivative 0, and `if(c, a, b)` differentiates to `if(c, a', b')`.
    pub fn derivative(&self, name: &str) -> Ast {
        self.simplify().diff(name)
    }

    /// Derivative of an already simplified tree (the result is simplified too).
    fn diff(&self, x: &str) -> Ast {
        use BinOp::*;
        match self {
            Ast::Num(_) => num(0.0),
            Ast::Var(n) => num(if n == x { 1.0 } else { 0.0 }),
            Ast::Neg(a) => mk_neg(a.diff(x)),
            Ast::Bin(op, a, b) => {
                let (a, b) = (&**a, &**b);
                match op {
                    Add => mk_bin(Add, a.diff(x), b.diff(x)),
                    Sub => mk_bin(Sub, a.diff(x), b.diff(x)),
                    Mul => mk_bin(
                        Add,
                        mk_bin(Mul, a.diff(x), b.clone()),
                        mk_bin(Mul, a.clone(), b.diff(x)),
                    ),
                    Div => {
                        let (da, db) = (a.diff(x), b.diff(x));
                        if is_num(&db, 0.0) {
                            // (a/b)' = a'/b when b does not depend on x
                            mk_bin(Div, da, b.clone())
                        } else {
                            // (a'b - a b') / b^2
                            mk_bin(
                                Div,
                                mk_bin(Sub, mk_bin(Mul, da, b.clone()), mk_bin(Mul, a.clone(), db)),
                                mk_bin(Pow, b.clone(), num(2.0)),
                            )
                        }
                    }
                    Pow => {
                        let (da, db) = (a.diff(x), b.diff(x));
                        if is_num(&db, 0.0) {
                            // b * a^(b-1) * a'
                            if is_num(&da, 0.0) {
                                return num(0.0);
                            }
                            let bm1 = mk_bin(Sub, b.clone(), num(1.0));
                            mk_bin(Mul, mk_bin(Mul, b.clone(), mk_bin(Pow, a.clone(), bm1)), da)
                        } else {
                            // a^b * (b' log(a) + b a'/a)
                            let t1 = mk_bin(Mul, db, mk_call1(Func1::Log, a.clone()));
                            let t2 = mk_bin(Div, mk_bin(Mul, b.clone(), da), a.clone());
                            mk_bin(Mul, self.clone(), mk_bin(Add, t1, t2))
                        }
                    }
                    Lt | Le | Gt | Ge => num(0.0),
                }
            }
            Ast::Call1(f, a) => {
                let da = a.diff(x);
                if is_num(&da, 0.0) {
                    return num(0.0);
                }
                let a = (**a).clone();
                let outer = match f {
                    Func1::Sin => mk_call1(Func1::Cos, a),
                    Func1::Cos => mk_neg(mk_call1(Func1::Sin, a)),
                    Func1::Tan => mk_bin(
                        Add,
                        num(1.0),
                        mk_bin(Pow, mk_call1(Func1::Tan, a), num(2.0)),
                    ),
                    Func1::Exp => self.clone(),
                    Func1::Log => return mk_bin(Div, da, a),
                    Func1::Sqrt => return mk_bin(Div, da, mk_bin(Mul, num(2.0), self.clone())),
                    // sign(a) = (a > 0) - (a < 0)
                    Func1::Abs => mk_bin(
                        Sub,
                        mk_bin(Gt, a.clone(), num(0.0)),
                        mk_bin(Lt, a, num(0.0)),
                    ),
                    Func1::Tanh => mk_bin(
                        Sub,
                        num(1.0),
                        mk_bin(Pow, mk_call1(Func1::Tanh, a), num(2.0)),
                    ),
                };
                mk_bin(Mul, outer, da)
            }
            Ast::Call2(f, a, b) => {
                let (da, db) = (a.diff(x), b.diff(x));
                match f {
                    Func2::Atan2 => {
                        // atan2(y, x)' = (x y' - y x') / (x^2 + y^2)
                        let (y, xx) = (&**a, &**b);
                        let numer =
                            mk_bin(Sub, mk_bin(Mul, xx.clone(), da), mk_bin(Mul, y.clone(), db));
                        if is_num(&numer, 0.0) {
                            return num(0.0);
                        }
                        let denom = mk_bin(
                            Add,
                            mk_bin(Pow, xx.clone(), num(2.0)),
                            mk_bin(Pow, y.clone(), num(2.0)),
                        );
                        mk_bin(Div, numer, denom)
                    }
                    Func2::Min => mk_if(mk_bin(Le, (**a).clone(), (**b).clone()), da, db),
                    Func2::Max => mk_if(mk_bin(Ge, (**a).clone(), (**b).clone()), da, db),
                }
            }
            Ast::If(c, a, b) => mk_if((**c).clone(), a.diff(x), b.diff(x)),
        }
    }
}
