//! Conversion rules (CC blocks): raw value to physical value.
//!
//! Supported, by `cc_type`: 0 identity, 1 linear (`P2·x + P1`), 2 rational
//! (`(P1·x² + P2·x + P3) / (P4·x² + P5·x + P6)`), 3 algebraic (a formula in `X`: numbers,
//! `+ - * / ^`, parentheses and `sqrt exp ln log log10 sin cos tan abs`), 4 value-to-value table
//! with linear interpolation, 5 value-to-value table without interpolation (the nearest key;
//! the lower key on a tie), 6 value-range-to-value (`min <= x <= max` for integer raw values,
//! `min <= x < max` for floating-point ones; the default value outside every range). Values
//! outside a table's keys take the first or last value. The text conversions (7 to 11) make a
//! channel text, not a number: such a channel is listed but not read.

use super::blocks::{Block, File, Result};

/// Type names by `cc_type`, for listings.
const KIND_NAMES: [&str; 12] = [
    "identity",
    "linear",
    "rational",
    "algebraic",
    "table with interpolation",
    "table without interpolation",
    "range to value",
    "value to text",
    "range to text",
    "text to value",
    "text to text",
    "bitfield text",
];

/// A conversion rule.
#[derive(Debug, Clone, PartialEq)]
pub enum Conversion {
    Identity,
    /// `factor · x + offset`.
    Linear {
        offset: f64,
        factor: f64,
    },
    /// `(p[0]·x² + p[1]·x + p[2]) / (p[3]·x² + p[4]·x + p[5])`.
    Rational([f64; 6]),
    Algebraic {
        formula: String,
        expr: Expr,
    },
    /// Keys strictly increasing, as many values as keys.
    Table {
        keys: Vec<f64>,
        values: Vec<f64>,
        interpolate: bool,
    },
    /// `(min, max, value)` triples and the value outside all of them.
    Ranges {
        ranges: Vec<(f64, f64, f64)>,
        default: f64,
    },
    /// A rule that does not give a number (`cc_type` 7 to 11, or an unknown type).
    NotNumeric {
        kind: String,
    },
}

impl Conversion {
    /// Reads the CC block at `offset` (0: identity).
    pub fn read(file: &File<'_>, offset: u64) -> Result<Conversion> {
        if offset == 0 {
            return Ok(Conversion::Identity);
        }
        let b = file.block(offset, &[b"CC"], "channel conversion")?;
        let kind = b.u8(0)?;
        let n_vals = b.u16(6)? as usize;
        let vals = (0..n_vals).map(|i| b.f64(24 + 8 * i)).collect::<Result<Vec<f64>>>()?;
        let need = |n: usize, b: &Block<'_>| -> Result<()> {
            if vals.len() < n {
                return b.err(format!(
                    "{} conversion needs {n} parameters, the block has {}",
                    KIND_NAMES[kind as usize],
                    vals.len()
                ));
            }
            Ok(())
        };
        Ok(match kind {
            0 => Conversion::Identity,
            1 => {
                need(2, &b)?;
                Conversion::Linear { offset: vals[0], factor: vals[1] }
            }
            2 => {
                need(6, &b)?;
                Conversion::Rational(vals[..6].try_into().expect("6 values"))
            }
            3 => {
                let formula = file.text(b.link(4), "algebraic conversion formula")?;
                match Expr::parse(&formula) {
                    Ok(expr) => Conversion::Algebraic { formula, expr },
                    Err(m) => return b.err(format!("algebraic formula `{formula}`: {m}")),
                }
            }
            4 | 5 => {
                if vals.len() < 2 || vals.len() % 2 != 0 {
                    return b.err(format!("a value table needs key/value pairs, the block has {} numbers", vals.len()));
                }
                let keys: Vec<f64> = vals.iter().step_by(2).copied().collect();
                let values: Vec<f64> = vals.iter().skip(1).step_by(2).copied().collect();
                if keys.iter().any(|k| k.is_nan()) || keys.windows(2).any(|w| w[1] <= w[0]) {
                    return b.err("the value table's keys do not strictly increase");
                }
                Conversion::Table { keys, values, interpolate: kind == 4 }
            }
            6 => {
                if vals.len() % 3 != 1 {
                    return b.err(format!(
                        "a range table needs min/max/value triples and a default, the block has {} numbers",
                        vals.len()
                    ));
                }
                let ranges = vals[..vals.len() - 1].chunks(3).map(|c| (c[0], c[1], c[2])).collect();
                Conversion::Ranges { ranges, default: vals[vals.len() - 1] }
            }
            7..=11 => Conversion::NotNumeric { kind: KIND_NAMES[kind as usize].to_string() },
            k => Conversion::NotNumeric { kind: format!("unknown conversion type {k}") },
        })
    }

    /// The physical value of raw value `x`; `raw_is_float` selects the range rule of type 6.
    pub fn apply(&self, x: f64, raw_is_float: bool) -> f64 {
        match self {
            Conversion::Identity => x,
            Conversion::Linear { offset, factor } => factor * x + offset,
            Conversion::Rational(p) => (p[0] * x * x + p[1] * x + p[2]) / (p[3] * x * x + p[4] * x + p[5]),
            Conversion::Algebraic { expr, .. } => expr.eval(x),
            Conversion::Table { keys, values, interpolate } => table(keys, values, *interpolate, x),
            Conversion::Ranges { ranges, default } => ranges
                .iter()
                .find(|(lo, hi, _)| *lo <= x && if raw_is_float { x < *hi } else { x <= *hi })
                .map(|r| r.2)
                .unwrap_or(*default),
            Conversion::NotNumeric { .. } => f64::NAN,
        }
    }

    /// True when the rule gives numbers.
    pub fn is_numeric(&self) -> bool {
        !matches!(self, Conversion::NotNumeric { .. })
    }

    /// True when the rule maps values to steps (a table without interpolation or a range
    /// table): such a channel is resampled with zero-order hold by default.
    pub fn is_stepwise(&self) -> bool {
        matches!(self, Conversion::Table { interpolate: false, .. } | Conversion::Ranges { .. })
    }

    /// A short description for listings, e.g. `linear 0.1·x + 5`.
    pub fn describe(&self) -> String {
        match self {
            Conversion::Identity => "identity".into(),
            Conversion::Linear { offset, factor } if *offset < 0.0 => format!("linear {factor}·x - {}", -offset),
            Conversion::Linear { offset, factor } => format!("linear {factor}·x + {offset}"),
            Conversion::Rational(p) => {
                format!("rational ({}x²+{}x+{})/({}x²+{}x+{})", p[0], p[1], p[2], p[3], p[4], p[5])
            }
            Conversion::Algebraic { formula, .. } => format!("algebraic {formula}"),
            Conversion::Table { keys, interpolate, .. } => {
                format!(
                    "table of {} points {}",
                    keys.len(),
                    if *interpolate { "interpolated" } else { "without interpolation" }
                )
            }
            Conversion::Ranges { ranges, .. } => format!("{} ranges to value", ranges.len()),
            Conversion::NotNumeric { kind } => format!("{kind} (not numeric)"),
        }
    }
}

fn table(keys: &[f64], values: &[f64], interpolate: bool, x: f64) -> f64 {
    let n = keys.len();
    if x <= keys[0] {
        return values[0];
    }
    if x >= keys[n - 1] {
        return values[n - 1];
    }
    // keys[i - 1] < x < keys[i] or x == keys[i - 1]
    let i = keys.partition_point(|&k| k <= x);
    let (k0, k1, v0, v1) = (keys[i - 1], keys[i], values[i - 1], values[i]);
    if interpolate {
        v0 + (v1 - v0) * (x - k0) / (k1 - k0)
    } else if x - k0 <= k1 - x {
        v0
    } else {
        v1
    }
}

/// An algebraic formula in `X`, parsed once.
#[derive(Debug, Clone, PartialEq)]
pub enum Expr {
    X,
    Num(f64),
    Neg(Box<Expr>),
    Bin(char, Box<Expr>, Box<Expr>),
    Call(Func, Box<Expr>),
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Func {
    Sqrt,
    Exp,
    Ln,
    Log10,
    Sin,
    Cos,
    Tan,
    Abs,
}

/// Formulas longer than this are refused (a real one is a line).
const MAX_FORMULA: usize = 4096;
/// Deepest nesting of parentheses and unary signs accepted.
const MAX_DEPTH: usize = 64;

impl Expr {
    /// Parses `formula`: `X` (or `X1`), numbers, `+ - * /`, `^` or `**` (right-associative),
    /// parentheses and the functions listed in the module docs.
    pub fn parse(formula: &str) -> std::result::Result<Expr, String> {
        if formula.len() > MAX_FORMULA {
            return Err(format!("longer than {MAX_FORMULA} characters"));
        }
        let mut p = Parser { s: formula.as_bytes(), at: 0, depth: 0 };
        let e = p.sum()?;
        p.skip_ws();
        if p.at != p.s.len() {
            return Err(format!(
                "unexpected `{}` at character {}",
                formula[p.at..].chars().next().unwrap_or(' '),
                p.at + 1
            ));
        }
        Ok(e)
    }

    pub fn eval(&self, x: f64) -> f64 {
        match self {
            Expr::X => x,
            Expr::Num(v) => *v,
            Expr::Neg(e) => -e.eval(x),
            Expr::Bin(op, a, b) => {
                let (a, b) = (a.eval(x), b.eval(x));
                match op {
                    '+' => a + b,
                    '-' => a - b,
                    '*' => a * b,
                    '/' => a / b,
                    _ => a.powf(b),
                }
            }
            Expr::Call(f, e) => {
                let v = e.eval(x);
                match f {
                    Func::Sqrt => v.sqrt(),
                    Func::Exp => v.exp(),
                    Func::Ln => v.ln(),
                    Func::Log10 => v.log10(),
                    Func::Sin => v.sin(),
                    Func::Cos => v.cos(),
                    Func::Tan => v.tan(),
                    Func::Abs => v.abs(),
                }
            }
        }
    }
}

struct Parser<'a> {
    s: &'a [u8],
    at: usize,
    depth: usize,
}

impl Parser<'_> {
    fn skip_ws(&mut self) {
        while self.s.get(self.at).is_some_and(|c| c.is_ascii_whitespace()) {
            self.at += 1;
        }
    }
    fn peek(&mut self) -> Option<u8> {
        self.skip_ws();
        self.s.get(self.at).copied()
    }
    fn deeper(&mut self) -> std::result::Result<(), String> {
        self.depth += 1;
        if self.depth > MAX_DEPTH { Err(format!("nested deeper than {MAX_DEPTH}")) } else { Ok(()) }
    }
    fn sum(&mut self) -> std::result::Result<Expr, String> {
        let mut e = self.product()?;
        while let Some(c @ (b'+' | b'-')) = self.peek() {
            self.at += 1;
            e = Expr::Bin(c as char, Box::new(e), Box::new(self.product()?));
        }
        Ok(e)
    }
    fn product(&mut self) -> std::result::Result<Expr, String> {
        let mut e = self.unary()?;
        loop {
            match self.peek() {
                Some(b'*') if self.s.get(self.at + 1) != Some(&b'*') => {
                    self.at += 1;
                    e = Expr::Bin('*', Box::new(e), Box::new(self.unary()?));
                }
                Some(b'/') => {
                    self.at += 1;
                    e = Expr::Bin('/', Box::new(e), Box::new(self.unary()?));
                }
                _ => return Ok(e),
            }
        }
    }
    fn power(&mut self) -> std::result::Result<Expr, String> {
        let base = self.atom()?;
        let op_len = match self.peek() {
            Some(b'^') => 1,
            Some(b'*') if self.s.get(self.at + 1) == Some(&b'*') => 2,
            _ => return Ok(base),
        };
        self.at += op_len;
        self.deeper()?;
        let exp = self.unary()?;
        self.depth -= 1;
        Ok(Expr::Bin('^', Box::new(base), Box::new(exp)))
    }
    fn unary(&mut self) -> std::result::Result<Expr, String> {
        match self.peek() {
            Some(b'-') => {
                self.at += 1;
                self.deeper()?;
                let e = self.unary()?;
                self.depth -= 1;
                Ok(Expr::Neg(Box::new(e)))
            }
            Some(b'+') => {
                self.at += 1;
                self.deeper()?;
                let e = self.unary()?;
                self.depth -= 1;
                Ok(e)
            }
            _ => self.power(),
        }
    }
    fn atom(&mut self) -> std::result::Result<Expr, String> {
        match self.peek() {
            Some(b'(') => {
                self.at += 1;
                self.deeper()?;
                let e = self.sum()?;
                self.depth -= 1;
                if self.peek() != Some(b')') {
                    return Err(format!("missing `)` at character {}", self.at + 1));
                }
                self.at += 1;
                Ok(e)
            }
            Some(c) if c.is_ascii_digit() || c == b'.' => {
                let start = self.at;
                while self.s.get(self.at).is_some_and(|c| c.is_ascii_digit() || *c == b'.') {
                    self.at += 1;
                }
                if matches!(self.s.get(self.at), Some(b'e' | b'E')) {
                    let mark = self.at;
                    self.at += 1;
                    if matches!(self.s.get(self.at), Some(b'+' | b'-')) {
                        self.at += 1;
                    }
                    if !self.s.get(self.at).is_some_and(u8::is_ascii_digit) {
                        self.at = mark;
                    }
                    while self.s.get(self.at).is_some_and(u8::is_ascii_digit) {
                        self.at += 1;
                    }
                }
                let text = std::str::from_utf8(&self.s[start..self.at]).expect("ASCII");
                text.parse().map(Expr::Num).map_err(|_| format!("`{text}` is not a number"))
            }
            Some(c) if c.is_ascii_alphabetic() => {
                let start = self.at;
                while self.s.get(self.at).is_some_and(|c| c.is_ascii_alphanumeric() || *c == b'_') {
                    self.at += 1;
                }
                let name = std::str::from_utf8(&self.s[start..self.at]).expect("ASCII");
                if name == "X" || name == "X1" || name == "x" {
                    return Ok(Expr::X);
                }
                let f = match name.to_ascii_lowercase().as_str() {
                    "sqrt" => Func::Sqrt,
                    "exp" => Func::Exp,
                    "ln" | "log" => Func::Ln,
                    "log10" => Func::Log10,
                    "sin" => Func::Sin,
                    "cos" => Func::Cos,
                    "tan" => Func::Tan,
                    "abs" => Func::Abs,
                    _ => return Err(format!("unknown name `{name}` (the variable is X)")),
                };
                if self.peek() != Some(b'(') {
                    return Err(format!("`{name}` needs `(` after it"));
                }
                Ok(Expr::Call(f, Box::new(self.atom()?)))
            }
            Some(c) => Err(format!("unexpected `{}` at character {}", c as char, self.at + 1)),
            None => Err("the formula ends too early".into()),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn formulas_follow_precedence() {
        let f = |s: &str, x: f64| Expr::parse(s).unwrap().eval(x);
        assert_eq!(f("X*2 + 1", 3.0), 7.0);
        assert_eq!(f("2^3^2", 0.0), 512.0);
        assert_eq!(f("-X**2", 3.0), -9.0);
        assert_eq!(f("2^-1", 0.0), 0.5);
        assert_eq!(f("(X+1)/(X-1)", 3.0), 2.0);
        assert!((f("sqrt(X) + ln(exp(1))", 4.0) - 3.0).abs() < 1e-12);
        assert_eq!(f("1.5e2 - X", 50.0), 100.0);
        for bad in ["", "X +", "foo(X)", "(X", "X X", "sqrt X"] {
            assert!(Expr::parse(bad).is_err(), "{bad}");
        }
        assert!(Expr::parse(&"(".repeat(100)).is_err());
    }

    #[test]
    fn tables_clamp_interpolate_and_pick_the_nearest_key() {
        let (k, v) = (vec![0.0, 10.0, 20.0], vec![0.0, 100.0, 50.0]);
        assert_eq!(table(&k, &v, true, -5.0), 0.0);
        assert_eq!(table(&k, &v, true, 5.0), 50.0);
        assert_eq!(table(&k, &v, true, 15.0), 75.0);
        assert_eq!(table(&k, &v, true, 25.0), 50.0);
        assert_eq!(table(&k, &v, false, 4.0), 0.0);
        assert_eq!(table(&k, &v, false, 5.0), 0.0);
        assert_eq!(table(&k, &v, false, 6.0), 100.0);
        assert_eq!(table(&k, &v, false, 10.0), 100.0);
        let r = Conversion::Ranges { ranges: vec![(0.0, 10.0, 1.0), (10.0, 20.0, 2.0)], default: -1.0 };
        assert_eq!(r.apply(10.0, false), 1.0);
        assert_eq!(r.apply(10.0, true), 2.0);
        assert_eq!(r.apply(30.0, true), -1.0);
    }
}
