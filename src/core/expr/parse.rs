//! Tokenizer and recursive-descent parser.
//!
//! Grammar (lowest to highest precedence):
//!
//! ```text
//! expr    := sum [ ("<" | "<=" | ">" | ">=") sum ]      (non-associative)
//! sum     := term { ("+" | "-") term }
//! term    := unary { ("*" | "/") unary }
//! unary   := ("-" | "+") unary | power
//! power   := primary [ "^" unary ]                      (right-associative via unary)
//! primary := number | "pi" | ident | ident "(" [ expr { "," expr } ] ")" | "(" expr ")"
//! ```
//!
//! Recursion and tree depth are bounded by [`MAX_NESTING`], so no input can overflow the stack.

use std::f64::consts::PI;

use super::ast::{mk_neg, Ast, BinOp, Func1, Func2};
use super::ExprError;

/// Maximal nesting depth (parentheses, unary operators, and expression-tree depth, which for
/// left-associative chains such as `a + b + c + ...` grows with the number of terms).
pub const MAX_NESTING: usize = 128;

#[derive(Clone, Debug, PartialEq)]
enum Tok {
    Num(f64),
    Ident(String),
    /// Operator or punctuation: `+ - * / ^ < <= > >= ( ) ,`
    Sym(&'static str),
    /// A character that starts no token.
    Bad(char),
    End,
}

#[derive(Clone, Debug)]
struct Token {
    tok: Tok,
    /// 0-based char offset.
    pos: usize,
    /// Source text of the token (for error messages).
    text: String,
}

impl Token {
    fn describe(&self) -> String {
        match self.tok {
            Tok::End => "end of input".to_string(),
            _ => format!("'{}'", self.text),
        }
    }
}

fn tokenize(src: &str) -> Vec<Token> {
    let chars: Vec<char> = src.chars().collect();
    let mut out = Vec::new();
    let mut i = 0;
    while i < chars.len() {
        let c = chars[i];
        let start = i;
        if c.is_whitespace() {
            i += 1;
            continue;
        }
        let tok = if c.is_ascii_digit()
            || (c == '.' && chars.get(i + 1).is_some_and(|d| d.is_ascii_digit()))
        {
            while i < chars.len() && chars[i].is_ascii_digit() {
                i += 1;
            }
            if i < chars.len() && chars[i] == '.' {
                i += 1;
                while i < chars.len() && chars[i].is_ascii_digit() {
                    i += 1;
                }
            }
            // exponent only if followed by [sign] digit; otherwise `e` starts the next token
            if i < chars.len() && (chars[i] == 'e' || chars[i] == 'E') {
                let mut j = i + 1;
                if j < chars.len() && (chars[j] == '+' || chars[j] == '-') {
                    j += 1;
                }
                if j < chars.len() && chars[j].is_ascii_digit() {
                    i = j;
                    while i < chars.len() && chars[i].is_ascii_digit() {
                        i += 1;
                    }
                }
            }
            let text: String = chars[start..i].iter().collect();
            match text.parse::<f64>() {
                Ok(v) => Tok::Num(v),
                Err(_) => Tok::Bad(c),
            }
        } else if c.is_ascii_alphabetic() || c == '_' {
            while i < chars.len() && (chars[i].is_ascii_alphanumeric() || chars[i] == '_') {
                i += 1;
            }
            Tok::Ident(chars[start..i].iter().collect())
        } else {
            let next = chars.get(i + 1).copied();
            let sym = match (c, next) {
                ('<', Some('=')) => Some("<="),
                ('>', Some('=')) => Some(">="),
                ('<', _) => Some("<"),
                ('>', _) => Some(">"),
                ('+', _) => Some("+"),
                ('-', _) => Some("-"),
                ('*', _) => Some("*"),
                ('/', _) => Some("/"),
                ('^', _) => Some("^"),
                ('(', _) => Some("("),
                (')', _) => Some(")"),
                (',', _) => Some(","),
                _ => None,
            };
            match sym {
                Some(s) => {
                    i += s.len();
                    Tok::Sym(s)
                }
                None => {
                    i += 1;
                    Tok::Bad(c)
                }
            }
        };
        out.push(Token {
            tok,
            pos: start,
            text: chars[start..i].iter().collect(),
        });
    }
    out.push(Token {
        tok: Tok::End,
        pos: chars.len(),
        text: String::new(),
    });
    out
}

type Node = (Ast, usize);

struct Parser {
    toks: Vec<Token>,
    i: usize,
    nesting: usize,
    /// Every variable occurrence with its position (for unknown-variable errors).
    vars: Vec<(String, usize)>,
}

impl Parser {
    fn peek(&self) -> &Token {
        // `toks` always ends with `End`, and `i` never moves past it.
        &self.toks[self.i.min(self.toks.len() - 1)]
    }

    fn bump(&mut self) -> Token {
        let t = self.peek().clone();
        if t.tok != Tok::End {
            self.i += 1;
        }
        t
    }

    fn is_sym(&self, s: &str) -> bool {
        matches!(self.peek().tok, Tok::Sym(x) if x == s)
    }

    fn error(&self, expected: &str) -> ExprError {
        let t = self.peek();
        ExprError::Parse {
            pos: t.pos,
            expected: expected.to_string(),
            found: t.describe(),
        }
    }

    fn enter(&mut self) -> Result<(), ExprError> {
        self.nesting += 1;
        if self.nesting > MAX_NESTING {
            return Err(ExprError::TooNested {
                pos: self.peek().pos,
                max: MAX_NESTING,
            });
        }
        Ok(())
    }

    fn leave(&mut self) {
        self.nesting -= 1;
    }

    fn node(&self, ast: Ast, depth: usize) -> Result<Node, ExprError> {
        if depth > MAX_NESTING {
            return Err(ExprError::TooNested {
                pos: self.peek().pos,
                max: MAX_NESTING,
            });
        }
        Ok((ast, depth))
    }

    fn binary(&self, op: BinOp, a: Node, b: Node) -> Result<Node, ExprError> {
        let d = 1 + a.1.max(b.1);
        self.node(Ast::Bin(op, Box::new(a.0), Box::new(b.0)), d)
    }

    fn cmp_op(&self) -> Option<BinOp> {
        match self.peek().tok {
            Tok::Sym("<") => Some(BinOp::Lt),
            Tok::Sym("<=") => Some(BinOp::Le),
            Tok::Sym(">") => Some(BinOp::Gt),
            Tok::Sym(">=") => Some(BinOp::Ge),
            _ => None,
        }
    }

    fn expr(&mut self) -> Result<Node, ExprError> {
        let lhs = self.sum()?;
        let Some(op) = self.cmp_op() else {
            return Ok(lhs);
        };
        self.bump();
        let rhs = self.sum()?;
        if self.cmp_op().is_some() {
            return Err(self.error("end of comparison (comparisons do not chain; use parentheses)"));
        }
        self.binary(op, lhs, rhs)
    }

    fn sum(&mut self) -> Result<Node, ExprError> {
        let mut lhs = self.term()?;
        loop {
            let op = match self.peek().tok {
                Tok::Sym("+") => BinOp::Add,
                Tok::Sym("-") => BinOp::Sub,
                _ => return Ok(lhs),
            };
            self.bump();
            let rhs = self.term()?;
            lhs = self.binary(op, lhs, rhs)?;
        }
    }

    fn term(&mut self) -> Result<Node, ExprError> {
        let mut lhs = self.unary()?;
        loop {
            let op = match self.peek().tok {
                Tok::Sym("*") => BinOp::Mul,
                Tok::Sym("/") => BinOp::Div,
                _ => return Ok(lhs),
            };
            self.bump();
            let rhs = self.unary()?;
            lhs = self.binary(op, lhs, rhs)?;
        }
    }

    fn unary(&mut self) -> Result<Node, ExprError> {
        let neg = match self.peek().tok {
            Tok::Sym("-") => true,
            Tok::Sym("+") => false,
            _ => return self.power(),
        };
        self.bump();
        self.enter()?;
        let (a, d) = self.unary()?;
        self.leave();
        if !neg {
            return Ok((a, d));
        }
        match a {
            // fold the sign into number literals (so `-2` is the literal -2)
            Ast::Num(_) => Ok((mk_neg(a), d)),
            a => self.node(Ast::Neg(Box::new(a)), d + 1),
        }
    }

    fn power(&mut self) -> Result<Node, ExprError> {
        let base = self.primary()?;
        if !self.is_sym("^") {
            return Ok(base);
        }
        self.bump();
        self.enter()?;
        let exp = self.unary()?;
        self.leave();
        self.binary(BinOp::Pow, base, exp)
    }

    fn primary(&mut self) -> Result<Node, ExprError> {
        let t = self.peek().clone();
        match t.tok {
            Tok::Num(v) => {
                self.bump();
                Ok((Ast::Num(v), 1))
            }
            Tok::Ident(name) => {
                self.bump();
                if self.is_sym("(") {
                    return self.call(name, t.pos);
                }
                if name == "pi" {
                    return Ok((Ast::Num(PI), 1));
                }
                if super::ast::FUNCTION_NAMES.contains(&name.as_str()) {
                    return Err(self.error(&format!("'(' after function name '{name}'")));
                }
                self.vars.push((name.clone(), t.pos));
                Ok((Ast::Var(name), 1))
            }
            Tok::Sym("(") => {
                self.bump();
                self.enter()?;
                let e = self.expr()?;
                if !self.is_sym(")") {
                    return Err(self.error("')'"));
                }
                self.bump();
                self.leave();
                Ok(e)
            }
            _ => Err(self.error("operand")),
        }
    }

    fn call(&mut self, name: String, pos: usize) -> Result<Node, ExprError> {
        enum F {
            One(Func1),
            Two(Func2),
            If,
        }
        let f = if let Some(f) = Func1::ALL.iter().find(|f| f.name() == name) {
            F::One(*f)
        } else if let Some(f) = Func2::ALL.iter().find(|f| f.name() == name) {
            F::Two(*f)
        } else if name == "if" {
            F::If
        } else {
            return Err(ExprError::UnknownFunction { name, pos });
        };
        self.bump(); // '('
        self.enter()?;
        let mut args: Vec<Node> = Vec::new();
        if !self.is_sym(")") {
            loop {
                args.push(self.expr()?);
                if self.is_sym(",") {
                    self.bump();
                } else if self.is_sym(")") {
                    break;
                } else {
                    return Err(self.error("',' or ')'"));
                }
            }
        }
        self.bump(); // ')'
        self.leave();
        let expected = match f {
            F::One(_) => 1,
            F::Two(_) => 2,
            F::If => 3,
        };
        if args.len() != expected {
            return Err(ExprError::Arity {
                name,
                pos,
                expected,
                found: args.len(),
            });
        }
        let depth = 1 + args.iter().map(|a| a.1).max().unwrap_or(0);
        let mut it = args.into_iter().map(|a| Box::new(a.0));
        let mut next = || it.next().unwrap_or_else(|| Box::new(Ast::Num(0.0)));
        let ast = match f {
            F::One(f) => Ast::Call1(f, next()),
            F::Two(f) => {
                let a = next();
                Ast::Call2(f, a, next())
            }
            F::If => {
                let (c, a) = (next(), next());
                Ast::If(c, a, next())
            }
        };
        self.node(ast, depth)
    }
}

/// Parses and returns the tree plus every variable occurrence with its position.
pub(crate) fn parse_spanned(src: &str) -> Result<(Ast, Vec<(String, usize)>), ExprError> {
    let mut p = Parser {
        toks: tokenize(src),
        i: 0,
        nesting: 0,
        vars: Vec::new(),
    };
    let (ast, _) = p.expr()?;
    if p.peek().tok != Tok::End {
        return Err(p.error("operator or end of input"));
    }
    Ok((ast, p.vars))
}

/// Parses an expression. Variables are not checked (any identifier that is not a function name
/// or `pi` is a variable); see [`parse_with_vars`].
pub fn parse(src: &str) -> Result<Ast, ExprError> {
    parse_spanned(src).map(|(ast, _)| ast)
}

/// Parses an expression and checks that every variable is one of `vars`, reporting the first
/// unknown one with its position.
pub fn parse_with_vars(src: &str, vars: &[&str]) -> Result<Ast, ExprError> {
    let (ast, used) = parse_spanned(src)?;
    check_vars(&used, vars)?;
    Ok(ast)
}

pub(crate) fn check_vars(used: &[(String, usize)], vars: &[&str]) -> Result<(), ExprError> {
    match used.iter().find(|(n, _)| !vars.contains(&n.as_str())) {
        Some((name, pos)) => Err(ExprError::UnknownVariable {
            name: name.clone(),
            pos: *pos,
            known: vars.iter().map(|s| s.to_string()).collect(),
        }),
        None => Ok(()),
    }
}
