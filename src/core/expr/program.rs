//! Compilation of expression trees to flat postfix tapes, and allocation-free evaluation.

use super::ast::{Ast, BinOp, Func1, Func2};
use super::parse::{check_vars, parse_spanned};
use super::ExprError;

/// Size of the fixed evaluation stack; a tape needing more slots is rejected at compile time
/// with [`ExprError::TooDeep`].
pub const MAX_STACK: usize = 64;

/// Most shared subexpressions of one program (see [`Program`]); beyond them a repeated call is
/// computed where it occurs, as before.
const MAX_SHARED: usize = 16;

/// The evaluation stack of a program at most this deep (most are): an evaluation then zeroes 8
/// values instead of [`MAX_STACK`] (the 512 bytes were a third of a `sin(0.1*t)` reference's
/// evaluation).
const SMALL_STACK: usize = 8;

/// One tape instruction. Operands are popped from / results pushed onto the evaluation stack.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Op {
    Const(f64),
    Var(u32),
    /// A shared subexpression, computed once per evaluation.
    Shared(u32),
    Add,
    Sub,
    Mul,
    Div,
    Neg,
    Square,
    PowI(i32),
    Powf,
    Sqrt,
    Sin,
    Cos,
    Tan,
    Exp,
    Log,
    Abs,
    Tanh,
    Atan2,
    Min,
    Max,
    Lt,
    Le,
    Gt,
    Ge,
    /// `if(c, a, b)` is `c, JumpIfZero(len a + 1), a, Jump(len b), b`: pops `c` and, when it
    /// is zero, skips the next `k` instructions (`a` and its `Jump`), so only the branch taken
    /// is computed (the car's reference path is a polynomial for 5 s and a sine after).
    JumpIfZero(u32),
    /// Skips the next `k` instructions (the other branch).
    Jump(u32),
    /// The binary operators with a variable, shared value or constant as their second operand
    /// (what `Var(k), Add` and so on were: one dispatch instead of two; [`fuse`]).
    AddVar(u32),
    SubVar(u32),
    MulVar(u32),
    DivVar(u32),
    AddShared(u32),
    SubShared(u32),
    MulShared(u32),
    DivShared(u32),
    AddConst(f64),
    SubConst(f64),
    MulConst(f64),
    DivConst(f64),
    /// Pops the value into output `k` (of the values, or of the Jacobian).
    Store(u32),
    /// Pops the value into shared subexpression `k`.
    StoreShared(u32),
    /// Pops `x` into shared subexpressions `j` and `k` as `sin x` and `cos x`, with one
    /// argument reduction (a program with both, as the crane's and the car's bases are).
    StoreSinCos(u32, u32),
}

impl Op {
    /// Net change of the stack pointer.
    fn stack_effect(self) -> isize {
        match self {
            Op::Const(_) | Op::Var(_) | Op::Shared(_) => 1,
            Op::Neg
            | Op::Square
            | Op::PowI(_)
            | Op::Sqrt
            | Op::Sin
            | Op::Cos
            | Op::Tan
            | Op::Exp
            | Op::Log
            | Op::Abs
            | Op::Tanh
            | Op::AddVar(_)
            | Op::SubVar(_)
            | Op::MulVar(_)
            | Op::DivVar(_)
            | Op::AddShared(_)
            | Op::SubShared(_)
            | Op::MulShared(_)
            | Op::DivShared(_)
            | Op::AddConst(_)
            | Op::SubConst(_)
            | Op::MulConst(_)
            | Op::DivConst(_) => 0,
            // `JumpIfZero` pops the condition; after branch `a`'s value is pushed, the scan goes
            // on through `b` from the depth before it, so `Jump` counts as popping `a`'s value
            Op::JumpIfZero(_) | Op::Jump(_) => -1,
            Op::Store(_) | Op::StoreShared(_) | Op::StoreSinCos(..) => -1,
            // the binary operators
            _ => -1,
        }
    }
}

/// How one output (or one Jacobian entry) is produced.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Slot {
    /// Identically zero (structural zero of the Jacobian).
    Zero,
    /// A constant.
    Const(f64),
    /// A copy of `vars[k]`.
    Var(u32),
    /// Run `ops[start..end]`.
    Tape(u32, u32),
}

/// What an evaluation runs for a list of slots ([`Program::link`]).
#[derive(Clone, Debug, Default)]
struct Linked {
    /// The computed slots' tapes, each followed by its store, as one tape.
    ops: Vec<Op>,
    /// The slots that are a copy of something (slot index, what): written after the tape.
    copies: Vec<(u32, Source)>,
}

/// What a copied slot holds.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Source {
    Const(f64),
    Var(u32),
    Shared(u32),
}

/// A compiled set of expressions over a fixed variable list, optionally with exact partial
/// derivatives with respect to a subset of the variables.
///
/// Immutable, `Send + Sync`, cheap to clone. Evaluation never allocates and never fails
/// (domain errors such as `log(-1)` yield NaN like the corresponding `f64` methods).
///
/// A function call (`sin`, `exp`, ...) that occurs more than once among the outputs and their
/// derivatives is computed once per evaluation and shared: the crane's basis has `sin(theta)`
/// and `cos(theta)` three times each, and each costs more than the rest of its expression.
#[derive(Clone, Debug)]
pub struct Program {
    sources: Vec<String>,
    vars: Vec<String>,
    diff_vars: Vec<String>,
    /// Simplified tree of each output.
    asts: Vec<Ast>,
    ops: Vec<Op>,
    /// The shared subexpressions' tapes, in order: each reads only those before it.
    shared: Vec<Slot>,
    /// Their trees, while compiling.
    shared_asts: Vec<Ast>,
    outputs: Vec<Slot>,
    /// Row-major `n_outputs x n_diff`.
    jac: Vec<Slot>,
    /// The deepest stack any of its tapes needs.
    depth: usize,
    /// What an evaluation runs: every shared tape then every output's (see [`Self::link`]).
    values: Linked,
    /// The same for the Jacobian's entries.
    jacobian: Linked,
}

impl Program {
    /// Parses and compiles `sources` over the variables `vars` (in the order of the slice later
    /// given to [`eval`](Self::eval)), with partial derivatives w.r.t. `diff_vars` (a subset of
    /// `vars`, possibly empty).
    ///
    /// Errors are wrapped in [`ExprError::InExpression`] naming the failing expression.
    pub fn compile(
        sources: &[&str],
        vars: &[&str],
        diff_vars: &[&str],
    ) -> Result<Program, ExprError> {
        Self::compile_with(sources, vars, diff_vars, true)
    }

    /// [`Self::compile`], sharing repeated calls or not (the reference of the tests).
    fn compile_with(
        sources: &[&str],
        vars: &[&str],
        diff_vars: &[&str],
        share: bool,
    ) -> Result<Program, ExprError> {
        check_var_lists(vars, diff_vars)?;
        let mut asts = Vec::with_capacity(sources.len());
        for (index, src) in sources.iter().enumerate() {
            let wrap = |e| in_expr(index, src, e);
            let (ast, used) = parse_spanned(src).map_err(wrap)?;
            check_vars(&used, vars).map_err(wrap)?;
            asts.push(ast);
        }
        let texts = sources.iter().map(|s| s.to_string()).collect();
        Self::build(&asts, texts, vars, diff_vars, share)
    }

    /// Like [`compile`](Self::compile) for already parsed trees. Unknown variables are reported
    /// with `pos: 0`; [`sources`](Self::sources) holds the trees' `Display` forms.
    pub fn from_asts(
        asts: &[Ast],
        vars: &[&str],
        diff_vars: &[&str],
    ) -> Result<Program, ExprError> {
        check_var_lists(vars, diff_vars)?;
        let texts: Vec<String> = asts.iter().map(|a| a.to_string()).collect();
        for (index, ast) in asts.iter().enumerate() {
            let mut used = Vec::new();
            ast.visit_vars(&mut |n| used.push((n.to_string(), 0)));
            check_vars(&used, vars).map_err(|e| in_expr(index, &texts[index], e))?;
        }
        Self::build(asts, texts, vars, diff_vars, true)
    }

    fn build(
        asts: &[Ast],
        sources: Vec<String>,
        vars: &[&str],
        diff_vars: &[&str],
        share: bool,
    ) -> Result<Program, ExprError> {
        let mut p = Program {
            sources,
            vars: vars.iter().map(|s| s.to_string()).collect(),
            diff_vars: diff_vars.iter().map(|s| s.to_string()).collect(),
            asts: Vec::with_capacity(asts.len()),
            ops: Vec::new(),
            shared: Vec::new(),
            shared_asts: Vec::new(),
            outputs: Vec::with_capacity(asts.len()),
            jac: Vec::with_capacity(asts.len() * diff_vars.len()),
            depth: 0,
            values: Linked::default(),
            jacobian: Linked::default(),
        };
        // every tree first (outputs, each followed by its derivatives), to find what repeats
        let mut trees = Vec::with_capacity(asts.len() * (1 + diff_vars.len()));
        for ast in asts {
            let simplified = ast.simplify();
            for name in diff_vars {
                trees.push(simplified.derivative(name));
            }
            p.asts.push(simplified);
        }
        if share {
            p.share_repeated_calls(&trees);
        }
        let d = diff_vars.len();
        for index in 0..asts.len() {
            let text = p.sources[index].clone();
            let wrap = |e| in_expr(index, &text, e);
            let out = p.asts[index].clone();
            let slot = p.add(&out).map_err(wrap)?;
            p.outputs.push(slot);
            for tree in &trees[index * d..(index + 1) * d] {
                let slot = p.add(tree).map_err(wrap)?;
                p.jac.push(slot);
            }
        }
        p.shared_asts = Vec::new();
        let mut values = Linked::default();
        p.link_shared(&mut values);
        p.link(&p.outputs, Op::Store, &mut values);
        let mut jacobian = Linked::default();
        p.link(&p.jac, Op::Store, &mut jacobian);
        (p.values, p.jacobian) = (values, jacobian);
        Ok(p)
    }

    /// Appends the shared slots (all tapes: each is a call) to `linked` as [`Self::link`] does,
    /// each stored as it is computed, except that a `sin` and a
    /// `cos` of the same argument are one [`Op::StoreSinCos`] where the first of them was (its
    /// argument reads only shared values before both).
    fn link_shared(&self, linked: &mut Linked) {
        let tape = |slot: Slot| match slot {
            Slot::Tape(a, b) => &self.ops[a as usize..b as usize],
            _ => &[],
        };
        let mut done = vec![false; self.shared.len()];
        for j in 0..self.shared.len() {
            if done[j] {
                continue;
            }
            let tj = tape(self.shared[j]);
            let pair = match tj.split_last() {
                Some((&Op::Sin, arg)) => (j + 1..self.shared.len())
                    .find(|&k| tape(self.shared[k]).split_last() == Some((&Op::Cos, arg)))
                    .map(|k| (arg, j, k)),
                Some((&Op::Cos, arg)) => (j + 1..self.shared.len())
                    .find(|&k| tape(self.shared[k]).split_last() == Some((&Op::Sin, arg)))
                    .map(|k| (arg, k, j)),
                _ => None,
            };
            match pair {
                Some((arg, s, c)) => {
                    fuse(arg, &mut linked.ops);
                    linked.ops.push(Op::StoreSinCos(s as u32, c as u32));
                    done[s] = true;
                    done[c] = true;
                }
                None => {
                    fuse(tj, &mut linked.ops);
                    linked.ops.push(Op::StoreShared(j as u32));
                }
            }
        }
    }

    /// Appends the slots to `linked`: each computed slot's tape ([`fuse`]d) then its store to
    /// index `k` (its place in `slots`), each copy (a constant, a variable, a shared value) to
    /// the copies. One tape per evaluation instead of one call per slot, copies without a
    /// dispatch each: the calls and dispatches, not the arithmetic, were most of a lift's time
    /// (the crane's nine functions took 106 ns, with 31 dispatches where there are now 16).
    /// Jumps are relative and each slot's tape leaves the stack as it found it, so the depth
    /// is the slots' deepest.
    fn link(&self, slots: &[Slot], store: fn(u32) -> Op, linked: &mut Linked) {
        for (k, &slot) in slots.iter().enumerate() {
            let k = k as u32;
            let tape = match slot {
                Slot::Zero => {
                    linked.copies.push((k, Source::Const(0.0)));
                    continue;
                }
                Slot::Const(c) => {
                    linked.copies.push((k, Source::Const(c)));
                    continue;
                }
                Slot::Var(v) => {
                    linked.copies.push((k, Source::Var(v)));
                    continue;
                }
                Slot::Tape(a, b) => &self.ops[a as usize..b as usize],
            };
            match tape {
                [Op::Shared(j)] => linked.copies.push((k, Source::Shared(*j))),
                _ => {
                    fuse(tape, &mut linked.ops);
                    linked.ops.push(store(k));
                }
            }
        }
    }

    /// Make each function call that occurs at least twice in the outputs and `derivatives` a
    /// shared subexpression (at most [`MAX_SHARED`]), shorter ones first so that each reads
    /// only those before it. A tape that fails to compile leaves the call unshared.
    fn share_repeated_calls(&mut self, derivatives: &[Ast]) {
        let mut seen: Vec<(Ast, usize)> = Vec::new();
        for tree in self.asts.iter().chain(derivatives) {
            count_calls(tree, &mut seen);
        }
        let mut repeated: Vec<Ast> = seen
            .into_iter()
            .filter(|(_, n)| *n >= 2)
            .map(|(a, _)| a)
            .collect();
        repeated.sort_by_key(|a| a.to_string().len());
        for call in repeated.into_iter().take(MAX_SHARED) {
            if let Ok(slot) = self.add_shared(&call) {
                self.shared.push(slot);
                self.shared_asts.push(call);
            }
        }
    }

    /// The tape of shared call `ast` itself: its arguments may use the earlier shared ones.
    fn add_shared(&mut self, ast: &Ast) -> Result<Slot, ExprError> {
        let start = self.ops.len();
        let mut ops = std::mem::take(&mut self.ops);
        let res = self.emit_node(ast, &mut ops);
        self.ops = ops;
        self.finish_tape(start, res)
    }

    /// Compiles one simplified tree into a slot (appending to the tape if needed).
    fn add(&mut self, ast: &Ast) -> Result<Slot, ExprError> {
        match ast {
            Ast::Num(v) if *v == 0.0 => return Ok(Slot::Zero),
            Ast::Num(v) => return Ok(Slot::Const(*v)),
            Ast::Var(name) => return Ok(Slot::Var(self.var_index(name)?)),
            _ => {}
        }
        let start = self.ops.len();
        let mut ops = std::mem::take(&mut self.ops);
        let res = self.emit(ast, &mut ops);
        self.ops = ops;
        self.finish_tape(start, res)
    }

    /// The tape `ops[start..]` just emitted with result `res`, checked for its stack depth.
    fn finish_tape(&mut self, start: usize, res: Result<(), ExprError>) -> Result<Slot, ExprError> {
        if let Err(e) = res {
            self.ops.truncate(start);
            return Err(e);
        }
        let (mut sp, mut max) = (0isize, 0isize);
        for op in &self.ops[start..] {
            sp += op.stack_effect();
            max = max.max(sp);
        }
        if max > MAX_STACK as isize || self.ops.len() > u32::MAX as usize {
            self.ops.truncate(start);
            return Err(ExprError::TooDeep { max: MAX_STACK });
        }
        self.depth = self.depth.max(max as usize);
        Ok(Slot::Tape(start as u32, self.ops.len() as u32))
    }

    fn var_index(&self, name: &str) -> Result<u32, ExprError> {
        self.vars
            .iter()
            .position(|v| v == name)
            .map(|k| k as u32)
            .ok_or_else(|| ExprError::UnknownVariable {
                name: name.to_string(),
                pos: 0,
                known: self.vars.clone(),
            })
    }

    /// Emit `ast`, reading a shared subexpression where it is one.
    fn emit(&self, ast: &Ast, ops: &mut Vec<Op>) -> Result<(), ExprError> {
        if let Some(k) = self.shared_asts.iter().position(|s| s == ast) {
            ops.push(Op::Shared(k as u32));
            return Ok(());
        }
        self.emit_node(ast, ops)
    }

    /// Emit the node `ast` itself (its children through [`Self::emit`]).
    fn emit_node(&self, ast: &Ast, ops: &mut Vec<Op>) -> Result<(), ExprError> {
        match ast {
            Ast::Num(v) => ops.push(Op::Const(*v)),
            Ast::Var(name) => ops.push(Op::Var(self.var_index(name)?)),
            Ast::Neg(a) => {
                self.emit(a, ops)?;
                ops.push(Op::Neg);
            }
            Ast::Bin(BinOp::Pow, a, b) => {
                self.emit(a, ops)?;
                match **b {
                    Ast::Num(2.0) => ops.push(Op::Square),
                    Ast::Num(0.5) => ops.push(Op::Sqrt),
                    Ast::Num(n) if n.fract() == 0.0 && n.abs() <= 1024.0 => {
                        ops.push(Op::PowI(n as i32))
                    }
                    _ => {
                        self.emit(b, ops)?;
                        ops.push(Op::Powf);
                    }
                }
            }
            Ast::Bin(op, a, b) => {
                self.emit(a, ops)?;
                self.emit(b, ops)?;
                ops.push(match op {
                    BinOp::Add => Op::Add,
                    BinOp::Sub => Op::Sub,
                    BinOp::Mul => Op::Mul,
                    BinOp::Div => Op::Div,
                    BinOp::Pow => Op::Powf,
                    BinOp::Lt => Op::Lt,
                    BinOp::Le => Op::Le,
                    BinOp::Gt => Op::Gt,
                    BinOp::Ge => Op::Ge,
                });
            }
            Ast::Call1(f, a) => {
                self.emit(a, ops)?;
                ops.push(match f {
                    Func1::Sin => Op::Sin,
                    Func1::Cos => Op::Cos,
                    Func1::Tan => Op::Tan,
                    Func1::Exp => Op::Exp,
                    Func1::Log => Op::Log,
                    Func1::Sqrt => Op::Sqrt,
                    Func1::Abs => Op::Abs,
                    Func1::Tanh => Op::Tanh,
                });
            }
            Ast::Call2(f, a, b) => {
                self.emit(a, ops)?;
                self.emit(b, ops)?;
                ops.push(match f {
                    Func2::Atan2 => Op::Atan2,
                    Func2::Min => Op::Min,
                    Func2::Max => Op::Max,
                });
            }
            Ast::If(c, a, b) => {
                self.emit(c, ops)?;
                let branch = ops.len();
                ops.push(Op::JumpIfZero(0));
                self.emit(a, ops)?;
                let join = ops.len();
                ops.push(Op::Jump(0));
                self.emit(b, ops)?;
                let skip = |from: usize, to: usize| u32::try_from(to - from - 1).ok();
                match (skip(branch, join + 1), skip(join, ops.len())) {
                    (Some(k_a), Some(k_b)) => {
                        ops[branch] = Op::JumpIfZero(k_a);
                        ops[join] = Op::Jump(k_b);
                    }
                    _ => return Err(ExprError::TooDeep { max: MAX_STACK }),
                }
            }
        }
        Ok(())
    }

    /// Number of expressions (outputs).
    pub fn n_outputs(&self) -> usize {
        self.outputs.len()
    }

    /// Number of variables expected by [`eval`](Self::eval).
    pub fn n_vars(&self) -> usize {
        self.vars.len()
    }

    /// Number of differentiation variables (Jacobian columns).
    pub fn n_diff(&self) -> usize {
        self.diff_vars.len()
    }

    /// The variable names, in evaluation order.
    pub fn vars(&self) -> &[String] {
        &self.vars
    }

    /// The differentiation variable names, in Jacobian column order.
    pub fn diff_vars(&self) -> &[String] {
        &self.diff_vars
    }

    /// The original text of each output.
    pub fn sources(&self) -> &[String] {
        &self.sources
    }

    /// The simplified tree actually compiled for output `i`.
    pub fn ast(&self, i: usize) -> &Ast {
        &self.asts[i]
    }

    /// Evaluates all outputs. `vars.len() == n_vars()`, `out.len() == n_outputs()`.
    /// Never allocates.
    #[inline]
    pub fn eval(&self, vars: &[f64], out: &mut [f64]) {
        if self.depth <= SMALL_STACK {
            self.eval_on::<SMALL_STACK>(vars, out, None);
        } else {
            self.eval_on::<MAX_STACK>(vars, out, None);
        }
    }

    /// Evaluation on a stack of `S` values (`S >= depth`), with the Jacobian if asked.
    #[inline(always)]
    fn eval_on<const S: usize>(&self, vars: &[f64], out: &mut [f64], jac: Option<&mut [f64]>) {
        debug_assert_eq!(vars.len(), self.vars.len(), "wrong number of variables");
        debug_assert_eq!(out.len(), self.outputs.len(), "wrong number of outputs");
        let mut st = [0.0f64; S];
        let mut shared = [0.0f64; MAX_SHARED];
        run(&self.values, vars, &mut shared, &mut st, out);
        if let Some(jac) = jac {
            debug_assert_eq!(jac.len(), self.jac.len(), "wrong Jacobian length");
            run(&self.jacobian, vars, &mut shared, &mut st, jac);
        }
    }

    /// Evaluates all outputs and the Jacobian, row-major:
    /// `jac[i * n_diff + j] = ∂out_i/∂diff_vars[j]`, `jac.len() == n_outputs * n_diff`.
    /// Structurally zero entries are written as 0 without evaluating anything. Never allocates.
    #[inline]
    pub fn eval_with_jacobian(&self, vars: &[f64], out: &mut [f64], jac: &mut [f64]) {
        if self.depth <= SMALL_STACK {
            self.eval_on::<SMALL_STACK>(vars, out, Some(jac));
        } else {
            self.eval_on::<MAX_STACK>(vars, out, Some(jac));
        }
    }

    /// True if `∂out_i/∂diff_vars[j]` is identically zero (structural sparsity).
    /// Panics if `i` or `j` is out of range.
    pub fn jacobian_is_zero(&self, i: usize, j: usize) -> bool {
        assert!(j < self.diff_vars.len(), "diff var index out of range");
        self.jac[i * self.diff_vars.len() + j] == Slot::Zero
    }

    /// `Some(k)` if output `i` is exactly the bare variable `vars[k]` (after simplification).
    /// Panics if `i` is out of range.
    pub fn output_is_variable(&self, i: usize) -> Option<usize> {
        match self.outputs[i] {
            Slot::Var(k) => Some(k as usize),
            _ => None,
        }
    }
}

/// Runs linked slots ([`Program::link`]) on the caller's fixed stack (`S` at least the
/// program's depth), its stores into `shared` and `out`. The compiler guarantees the stack
/// never exceeds the depth, every operator finds its operands and every store its place, so
/// the indexing cannot fail.
#[inline]
fn run<const S: usize>(
    linked: &Linked,
    vars: &[f64],
    shared: &mut [f64; MAX_SHARED],
    st: &mut [f64; S],
    out: &mut [f64],
) {
    run_tape(&linked.ops, vars, shared, st, out);
    for &(k, copy) in &linked.copies {
        out[k as usize] = match copy {
            Source::Const(c) => c,
            Source::Var(v) => vars[v as usize],
            Source::Shared(j) => shared[j as usize],
        };
    }
}

/// The tape of [`run`].
#[inline]
fn run_tape<const S: usize>(
    ops: &[Op],
    vars: &[f64],
    shared: &mut [f64; MAX_SHARED],
    st: &mut [f64; S],
    out: &mut [f64],
) {
    // The top of the stack is `top`, in a register; the values below it are st[..sp], the
    // first of them a placeholder (what `top` held before the first push). A chain of unary
    // and binary operators then never goes through memory.
    let mut top = 0.0f64;
    let mut sp = 0usize;
    macro_rules! push {
        ($v:expr) => {{
            let v = $v;
            st[sp] = top;
            sp += 1;
            top = v;
        }};
    }
    macro_rules! pop {
        () => {{
            let v = top;
            sp -= 1;
            top = st[sp];
            v
        }};
    }
    macro_rules! un {
        ($f:expr) => {
            top = $f(top)
        };
    }
    macro_rules! bi {
        ($f:expr) => {{
            sp -= 1;
            top = $f(st[sp], top);
        }};
    }
    let mut pc = 0;
    while let Some(op) = ops.get(pc) {
        pc += 1;
        match *op {
            Op::Const(c) => push!(c),
            Op::Var(k) => push!(vars[k as usize]),
            Op::Shared(k) => push!(shared[k as usize]),
            Op::Add => bi!(|a, b| a + b),
            Op::Sub => bi!(|a, b| a - b),
            Op::Mul => bi!(|a, b| a * b),
            Op::Div => bi!(|a, b| a / b),
            Op::Neg => un!(|x: f64| -x),
            Op::Square => un!(|x: f64| x * x),
            Op::PowI(n) => un!(|x: f64| x.powi(n)),
            Op::Powf => bi!(f64::powf),
            // the functions as the tree evaluates them (`Func1::apply`: libm's trigonometry)
            Op::Sqrt => un!(|x| Func1::Sqrt.apply(x)),
            Op::Sin => un!(|x| Func1::Sin.apply(x)),
            Op::Cos => un!(|x| Func1::Cos.apply(x)),
            Op::Tan => un!(|x| Func1::Tan.apply(x)),
            Op::Exp => un!(|x| Func1::Exp.apply(x)),
            Op::Log => un!(|x| Func1::Log.apply(x)),
            Op::Abs => un!(|x| Func1::Abs.apply(x)),
            Op::Tanh => un!(|x| Func1::Tanh.apply(x)),
            Op::Atan2 => bi!(f64::atan2),
            Op::Min => bi!(f64::min),
            Op::Max => bi!(f64::max),
            Op::Lt => bi!(|a, b| BinOp::Lt.apply(a, b)),
            Op::Le => bi!(|a, b| BinOp::Le.apply(a, b)),
            Op::Gt => bi!(|a, b| BinOp::Gt.apply(a, b)),
            Op::Ge => bi!(|a, b| BinOp::Ge.apply(a, b)),
            Op::JumpIfZero(k) => {
                if pop!() == 0.0 {
                    pc += k as usize;
                }
            }
            Op::Jump(k) => pc += k as usize,
            Op::AddVar(k) => top += vars[k as usize],
            Op::SubVar(k) => top -= vars[k as usize],
            Op::MulVar(k) => top *= vars[k as usize],
            Op::DivVar(k) => top /= vars[k as usize],
            Op::AddShared(k) => top += shared[k as usize],
            Op::SubShared(k) => top -= shared[k as usize],
            Op::MulShared(k) => top *= shared[k as usize],
            Op::DivShared(k) => top /= shared[k as usize],
            Op::AddConst(c) => top += c,
            Op::SubConst(c) => top -= c,
            Op::MulConst(c) => top *= c,
            Op::DivConst(c) => top /= c,
            Op::Store(k) => out[k as usize] = pop!(),
            Op::StoreShared(k) => shared[k as usize] = pop!(),
            Op::StoreSinCos(j, k) => {
                (shared[j as usize], shared[k as usize]) = Func1::sin_cos(pop!());
            }
        }
    }
}

/// Appends `tape` to `ops` with each load followed by a binary operator as one instruction
/// (`Var(k), Mul` as `MulVar(k)`: the same operands in the same order, so the same bits). A
/// tape with jumps is appended as it is: its offsets count instructions.
fn fuse(tape: &[Op], ops: &mut Vec<Op>) {
    if tape
        .iter()
        .any(|op| matches!(op, Op::JumpIfZero(_) | Op::Jump(_)))
    {
        ops.extend_from_slice(tape);
        return;
    }
    let mut i = 0;
    while i < tape.len() {
        let fused = match (tape[i], tape.get(i + 1)) {
            (Op::Var(k), Some(Op::Add)) => Some(Op::AddVar(k)),
            (Op::Var(k), Some(Op::Sub)) => Some(Op::SubVar(k)),
            (Op::Var(k), Some(Op::Mul)) => Some(Op::MulVar(k)),
            (Op::Var(k), Some(Op::Div)) => Some(Op::DivVar(k)),
            (Op::Shared(k), Some(Op::Add)) => Some(Op::AddShared(k)),
            (Op::Shared(k), Some(Op::Sub)) => Some(Op::SubShared(k)),
            (Op::Shared(k), Some(Op::Mul)) => Some(Op::MulShared(k)),
            (Op::Shared(k), Some(Op::Div)) => Some(Op::DivShared(k)),
            (Op::Const(c), Some(Op::Add)) => Some(Op::AddConst(c)),
            (Op::Const(c), Some(Op::Sub)) => Some(Op::SubConst(c)),
            (Op::Const(c), Some(Op::Mul)) => Some(Op::MulConst(c)),
            (Op::Const(c), Some(Op::Div)) => Some(Op::DivConst(c)),
            _ => None,
        };
        match fused {
            Some(op) => {
                ops.push(op);
                i += 2;
            }
            None => {
                ops.push(tape[i]);
                i += 1;
            }
        }
    }
}

/// Count the expensive calls in `ast` (each occurrence) into `seen`.
fn count_calls(ast: &Ast, seen: &mut Vec<(Ast, usize)>) {
    let expensive = match ast {
        Ast::Call1(f, _) => !matches!(f, Func1::Abs),
        Ast::Call2(f, _, _) => matches!(f, Func2::Atan2),
        _ => false,
    };
    if expensive {
        match seen.iter_mut().find(|(a, _)| a == ast) {
            Some((_, n)) => *n += 1,
            None => seen.push((ast.clone(), 1)),
        }
    }
    match ast {
        Ast::Num(_) | Ast::Var(_) => {}
        Ast::Neg(a) | Ast::Call1(_, a) => count_calls(a, seen),
        Ast::Bin(_, a, b) | Ast::Call2(_, a, b) => {
            count_calls(a, seen);
            count_calls(b, seen);
        }
        Ast::If(c, a, b) => {
            count_calls(c, seen);
            count_calls(a, seen);
            count_calls(b, seen);
        }
    }
}

fn in_expr(index: usize, text: &str, e: ExprError) -> ExprError {
    ExprError::InExpression {
        index,
        text: text.to_string(),
        error: Box::new(e),
    }
}

fn check_var_lists(vars: &[&str], diff_vars: &[&str]) -> Result<(), ExprError> {
    let bad = |name: &str, reason: &str| ExprError::BadVariableList {
        name: name.to_string(),
        reason: reason.to_string(),
    };
    for (i, v) in vars.iter().enumerate() {
        if vars[..i].contains(v) {
            return Err(bad(v, "listed twice in the variables"));
        }
    }
    for (i, v) in diff_vars.iter().enumerate() {
        if !vars.contains(v) {
            return Err(bad(
                v,
                "differentiation variable is not one of the variables",
            ));
        }
        if diff_vars[..i].contains(v) {
            return Err(bad(v, "listed twice in the differentiation variables"));
        }
    }
    Ok(())
}

/// Convenience: compiles one expression over `vars`, without derivatives.
pub fn compile_one(src: &str, vars: &[&str]) -> Result<Program, ExprError> {
    Program::compile(&[src], vars, &[])
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    /// The crane's basis and a nested repeat: each repeated call is computed once, and every
    /// output and derivative is exactly what the expression compiled alone without sharing
    /// gives, at seeded random points.
    #[test]
    fn repeated_calls_are_shared_with_the_same_values() {
        let basis = [
            "x",
            "sin(theta)",
            "cos(theta)",
            "F*cos(theta)",
            "sin(theta)*cos(theta)",
            "thetadot^2*sin(theta)",
            "exp(sin(theta)) - 2*exp(sin(theta))",
        ];
        let vars = ["x", "theta", "thetadot", "F"];
        let diff = ["F", "theta"];
        let p = Program::compile(&basis, &vars, &diff).unwrap();
        // sin(theta), cos(theta), exp(sin(theta)) (its own argument read from the first)
        assert_eq!(p.shared.len(), 3, "{:?}", p.shared);
        let alone: Vec<Program> = basis
            .iter()
            .map(|b| Program::compile_with(&[b], &vars, &diff, false).unwrap())
            .collect();
        assert!(alone.iter().all(|q| q.shared.is_empty()));
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        let (mut out, mut jac) = (vec![0.0; basis.len()], vec![0.0; basis.len() * 2]);
        for _ in 0..100 {
            let v: Vec<f64> = (0..4).map(|_| rng.random_range(-3.0..3.0)).collect();
            p.eval_with_jacobian(&v, &mut out, &mut jac);
            for (i, q) in alone.iter().enumerate() {
                let (mut o, mut j) = ([0.0], [0.0, 0.0]);
                q.eval_with_jacobian(&v, &mut o, &mut j);
                assert_eq!(out[i].to_bits(), o[0].to_bits(), "{} at {v:?}", basis[i]);
                assert_eq!(&jac[2 * i..2 * i + 2], &j, "d {} at {v:?}", basis[i]);
            }
        }
    }

    /// An `if` computes only the branch taken (jumps over the other), with the values of the
    /// tree: nested, inside arithmetic, with a branch that would be NaN when not taken, and in
    /// the derivatives.
    #[test]
    fn branches_jump_to_the_one_taken() {
        let src = "x^3 + if(x < 0, if(y > 1, log(-x), sqrt(y)), 2*y) - if(y, 1, 2)";
        let p = Program::compile(&[src], &["x", "y"], &["x", "y"]).unwrap();
        assert!(p.ops.iter().any(|op| matches!(op, Op::JumpIfZero(_))));
        for (x, y) in [
            (-2.0, 3.0),
            (-2.0, 0.25),
            (1.5, 0.0),
            (0.0, -1.0),
            (-0.5, 1.0),
        ] {
            let (mut out, mut jac) = ([0.0], [0.0; 2]);
            p.eval_with_jacobian(&[x, y], &mut out, &mut jac);
            let tree = crate::expr::tests::eval_ast(p.ast(0), &["x", "y"], &[x, y]);
            assert_eq!(out[0].to_bits(), tree.to_bits(), "({x}, {y})");
            let expect_dx = 3.0 * x * x + if x < 0.0 && y > 1.0 { 1.0 / x } else { 0.0 };
            assert!(
                (jac[0] - expect_dx).abs() < 1e-12,
                "d/dx at ({x}, {y}): {}",
                jac[0]
            );
        }
    }

    /// Programs on both sides of the small stack's depth evaluate as their trees, with their
    /// Jacobians (a deeper one on the small stack would index past it).
    /// A `sin` and a `cos` of one argument are computed together, to the same bits as apart,
    /// over arguments small, reduced, huge and not finite.
    #[test]
    fn sin_and_cos_of_one_argument_are_one_instruction() {
        let srcs = [
            "x*sin(2*x)",
            "cos(2*x)*y",
            "sin(2*x)*cos(2*x)",
            "cos(y)",
            "cos(y)+1",
        ];
        let p = Program::compile(&srcs, &["x", "y"], &["x"]).unwrap();
        let plain = Program::compile_with(&srcs, &["x", "y"], &["x"], false).unwrap();
        let pairs = p
            .values
            .ops
            .iter()
            .filter(|op| matches!(op, Op::StoreSinCos(..)));
        assert_eq!(pairs.count(), 1, "{:?}", p.values.ops);
        let xs = [
            0.0,
            1e-300,
            1e-9,
            0.3,
            -0.7,
            0.9,
            2.0,
            -7.5,
            1e5,
            1e22,
            f64::INFINITY,
            f64::NAN,
        ];
        for &x in &xs {
            let (s, c) = Func1::sin_cos(x);
            assert_eq!(s.to_bits(), Func1::Sin.apply(x).to_bits(), "sin {x}");
            assert_eq!(c.to_bits(), Func1::Cos.apply(x).to_bits(), "cos {x}");
            let vars = [x, 0.4];
            let (mut a, mut b) = ([0.0; 5], [0.0; 5]);
            let (mut ja, mut jb) = ([0.0; 5], [0.0; 5]);
            p.eval_with_jacobian(&vars, &mut a, &mut ja);
            plain.eval_with_jacobian(&vars, &mut b, &mut jb);
            for k in 0..5 {
                assert_eq!(a[k].to_bits(), b[k].to_bits(), "{} at {x}", srcs[k]);
                assert_eq!(ja[k].to_bits(), jb[k].to_bits(), "d/dx {} at {x}", srcs[k]);
            }
        }
    }

    /// Outputs and Jacobian entries that are copies (a constant, zero, a variable, a shared
    /// value) are written beside the tape, every one of them, whatever the buffers held; the
    /// fused instructions keep the operands' order.
    #[test]
    fn copies_and_fused_instructions_are_the_trees() {
        let srcs = [
            "0", "2.5", "y", "sin(x)", "x*sin(x)", "y-x", "x/y", "x-sin(x)", "x/sin(x)", "3-x",
            "x-3", "3/x", "x/3", "sin(x)-y",
        ];
        let p = Program::compile(&srcs, &["x", "y"], &["x", "y"]).unwrap();
        assert!(p.values.ops.iter().any(|op| matches!(op, Op::SubVar(_))));
        assert!(p.values.ops.iter().any(|op| matches!(op, Op::DivShared(_))));
        assert!(p.values.ops.iter().any(|op| matches!(op, Op::SubConst(_))));
        assert!(p.values.copies.len() >= 4, "{:?}", p.values.copies);
        let vars = [0.7, -1.3];
        let mut out = [f64::NAN; 14];
        let mut jac = [f64::NAN; 28];
        p.eval_with_jacobian(&vars, &mut out, &mut jac);
        for (i, o) in out.iter().enumerate() {
            let tree = crate::expr::tests::eval_ast(p.ast(i), &["x", "y"], &vars);
            assert_eq!(o.to_bits(), tree.to_bits(), "{}: {o} vs {tree}", srcs[i]);
        }
        for (k, d) in jac.iter().enumerate() {
            assert!(d.is_finite(), "entry {k}");
        }
        assert_eq!(
            (jac[0], jac[1], jac[2], jac[3], jac[4], jac[5]),
            (0.0, 0.0, 0.0, 0.0, 0.0, 1.0)
        );
    }

    #[test]
    fn shallow_and_deep_programs_evaluate_alike() {
        let mut depths = Vec::new();
        for depth in [1, 3, 4, 5, 20] {
            // x*(y+(x*(y+...))) nests one stack value per operator
            let mut src = "x".to_string();
            for i in 0..depth {
                src = format!("{}*(0.5+{src})", if i % 2 == 0 { "y" } else { "x" });
            }
            let p = Program::compile(&[&src], &["x", "y"], &["x"]).unwrap();
            depths.push(p.depth);
            let (mut out, mut jac) = ([0.0], [0.0]);
            p.eval_with_jacobian(&[0.7, -1.3], &mut out, &mut jac);
            let tree = crate::expr::tests::eval_ast(p.ast(0), &["x", "y"], &[0.7, -1.3]);
            assert!(
                (out[0] - tree).abs() <= 1e-12 * (1.0 + tree.abs()),
                "{depth}"
            );
            assert!(jac[0].is_finite() && jac[0] != 0.0, "{depth}: {}", jac[0]);
        }
        assert!(depths.iter().any(|d| *d <= SMALL_STACK), "{depths:?}");
        assert!(depths.iter().any(|d| *d > SMALL_STACK), "{depths:?}");
    }

    /// The tape computes each function as the tree does (`Func1::apply`), bit for bit: one
    /// definition of each (the tape had its own, glibc's `sin` where the tree had libm's).
    #[test]
    fn tape_functions_are_the_trees() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(9);
        for name in ["sin", "cos", "tan", "exp", "log", "sqrt", "abs", "tanh"] {
            let p = compile_one(&format!("{name}(x)"), &["x"]).unwrap();
            let Ast::Call1(f, _) = p.ast(0) else {
                panic!("{name}(x) compiled to {:?}", p.ast(0));
            };
            for _ in 0..200 {
                let x: f64 = rng.random_range(0.01..40.0);
                let mut out = [0.0];
                p.eval(&[x], &mut out);
                assert_eq!(out[0].to_bits(), f.apply(x).to_bits(), "{name}({x})");
            }
        }
    }
}
