//! A small expression language for lifting bases, outputs, references and plant right-hand sides.
//!
//! # Why this module exists
//!
//! The controller evaluates user-written formulas (Koopman basis functions of states and inputs,
//! output maps, references as functions of `t`, plant ODE right-hand sides) inside its inner
//! Newton–Raphson loop, thousands of times per control step. That shapes the design:
//!
//! * **Parse once.** Text is parsed into an [`Ast`] and then compiled into a [`Program`] a single
//!   time, at configuration load. All errors (syntax, unknown names, arity, nesting) are reported
//!   there, with the 0-based character position in the source, never during the control loop.
//! * **Flat tape, no allocation.** Each expression becomes a postfix instruction tape evaluated on
//!   a fixed-size stack array living on the Rust stack. The maximal stack depth is computed at
//!   compile time (and rejected above [`MAX_STACK`]), so [`Program::eval`] and
//!   [`Program::eval_with_jacobian`] never touch the heap and never fail.
//! * **Exact symbolic derivatives.** The Newton step needs ∂(lifted state)/∂u. Rather than finite
//!   differences (noisy, step-size dependent) or runtime automatic differentiation (slower, more
//!   code in the hot loop), derivatives are taken symbolically at compile time, simplified
//!   (constant folding, `x*0 = 0`, `x*1 = x`, …) and compiled like any other expression. An
//!   identically-zero partial derivative is known at compile time, so the Jacobian's structural
//!   sparsity is free ([`Program::jacobian_is_zero`]) and costs nothing to evaluate.
//! * **Fast paths.** Outputs that are bare variables (the first basis functions are usually the
//!   states themselves) or constants are copied, not interpreted.
//!
//! # Language
//!
//! Numbers (`1`, `1.5`, `.5`, `1e-3`, `2.5E+4`), the constant `pi`, variables
//! (`[A-Za-z_][A-Za-z0-9_]*`, names supplied by the caller), binary `+ - * / ^`, unary `-`/`+`,
//! parentheses, functions `sin cos tan exp log sqrt abs tanh` (one argument),
//! `atan2(y, x) min(a, b) max(a, b)` (two arguments), comparisons `< <= > >=` (lowest
//! precedence, non-associative, value `1.0` or `0.0`) and `if(cond, a, b)` (`a` if `cond != 0`,
//! else `b`; both branches may be evaluated).
//!
//! `^` is right-associative and binds tighter than unary minus (`-x^2 == -(x^2)`, `2^3^2 == 512`);
//! the exponent may itself carry a unary minus (`2^-1 == 0.5`). Function names and `pi` are
//! reserved: they cannot be used as variable names.
//!
//! ```
//! use knr::expr::Program;
//! let p = Program::compile(&["x1", "wL*sin(x1)"], &["x1", "wL"], &["wL"]).unwrap();
//! let (mut out, mut jac) = ([0.0; 2], [0.0; 2]);
//! p.eval_with_jacobian(&[0.5, 2.0], &mut out, &mut jac);
//! assert_eq!(out, [0.5, 2.0 * 0.5f64.sin()]);
//! assert_eq!(jac, [0.0, 0.5f64.sin()]);
//! ```

mod ast;
mod parse;
mod program;

#[cfg(test)]
mod proptests;
#[cfg(test)]
mod tests;

use std::fmt;

pub use ast::{Ast, BinOp, Func1, Func2};
pub use parse::{parse, parse_with_vars, MAX_NESTING};
pub use program::{compile_one, Program, MAX_STACK};

/// Everything that can go wrong when parsing or compiling expressions.
///
/// Positions (`pos`) are 0-based character (not byte) offsets into the source; the `Display`
/// output reports them as 1-based columns.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum ExprError {
    /// Syntax error: at `pos`, the parser wanted `expected` but saw `found`.
    Parse {
        /// 0-based character offset.
        pos: usize,
        /// What would have been acceptable, e.g. `"')'"` or `"operand"`.
        expected: String,
        /// What was found, e.g. `"'*'"` or `"end of input"`.
        found: String,
    },
    /// A variable name that is not in the caller's variable list.
    UnknownVariable {
        /// The offending name.
        name: String,
        /// 0-based character offset (0 when compiling a prebuilt [`Ast`]).
        pos: usize,
        /// The names that would have been accepted.
        known: Vec<String>,
    },
    /// `name(...)` where `name` is not a known function.
    UnknownFunction {
        /// The offending name.
        name: String,
        /// 0-based character offset of the name.
        pos: usize,
    },
    /// A known function called with the wrong number of arguments.
    Arity {
        /// Function name.
        name: String,
        /// 0-based character offset of the name.
        pos: usize,
        /// Number of arguments the function takes.
        expected: usize,
        /// Number of arguments given.
        found: usize,
    },
    /// The compiled tape would need more than `max` evaluation-stack slots ([`MAX_STACK`]).
    TooDeep {
        /// The limit.
        max: usize,
    },
    /// Parenthesis/operator nesting (tree depth) exceeds `max` ([`MAX_NESTING`]).
    TooNested {
        /// 0-based character offset where the limit was crossed.
        pos: usize,
        /// The limit.
        max: usize,
    },
    /// A name in `diff_vars` that is not in `vars`, or a duplicate in `vars`/`diff_vars`.
    BadVariableList {
        /// The offending name.
        name: String,
        /// Human-readable reason.
        reason: String,
    },
    /// An error in expression number `index` (0-based) of a [`Program`].
    InExpression {
        /// Index of the failing expression in the `sources`/`asts` slice.
        index: usize,
        /// Source text of the failing expression (its `Display` form for prebuilt ASTs).
        text: String,
        /// The underlying error.
        error: Box<ExprError>,
    },
}

impl ExprError {
    /// The innermost error (strips any [`ExprError::InExpression`] wrappers).
    pub fn root(&self) -> &ExprError {
        match self {
            ExprError::InExpression { error, .. } => error.root(),
            e => e,
        }
    }

    /// The 0-based character position of the innermost error, if it has one.
    pub fn pos(&self) -> Option<usize> {
        match self.root() {
            ExprError::Parse { pos, .. }
            | ExprError::UnknownVariable { pos, .. }
            | ExprError::UnknownFunction { pos, .. }
            | ExprError::Arity { pos, .. }
            | ExprError::TooNested { pos, .. } => Some(*pos),
            _ => None,
        }
    }
}

impl fmt::Display for ExprError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            ExprError::Parse {
                pos,
                expected,
                found,
            } => write!(
                f,
                "at column {}: expected {expected}, found {found}",
                pos + 1
            ),
            ExprError::UnknownVariable { name, pos, known } => write!(
                f,
                "at column {}: unknown variable '{name}' (known: {})",
                pos + 1,
                if known.is_empty() {
                    "none".to_string()
                } else {
                    known.join(", ")
                }
            ),
            ExprError::UnknownFunction { name, pos } => write!(
                f,
                "at column {}: unknown function '{name}' (known: {})",
                pos + 1,
                ast::FUNCTION_NAMES.join(", ")
            ),
            ExprError::Arity {
                name,
                pos,
                expected,
                found,
            } => write!(
                f,
                "at column {}: function '{name}' takes {expected} argument{}, found {found}",
                pos + 1,
                if *expected == 1 { "" } else { "s" }
            ),
            ExprError::TooDeep { max } => write!(
                f,
                "expression needs more than {max} evaluation stack slots; simplify or split it"
            ),
            ExprError::TooNested { pos, max } => write!(
                f,
                "at column {}: expression nested deeper than {max} levels",
                pos + 1
            ),
            ExprError::BadVariableList { name, reason } => {
                write!(f, "variable '{name}': {reason}")
            }
            ExprError::InExpression { index, text, error } => {
                write!(f, "expression {index} {text:?}: {error}")
            }
        }
    }
}
