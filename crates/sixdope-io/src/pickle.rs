//! A small, safe Python pickle reader (protocols 0 to 5) for dataset metadata such as HO3D's
//! `meta/*.pkl`: dicts, lists, tuples, sets, numbers, strings, bytes, `None`, and numpy arrays
//! and scalars as numpy pickles them (`numpy.core.multiarray._reconstruct` + `numpy.dtype` +
//! `BUILD` with the raw buffer; `numpy._core` names of numpy 2; `_frombuffer` of protocol 5;
//! `_codecs.encode` bytes of Python 3 protocol 2; Python 2 `str` buffers).
//!
//! Nothing is executed: a global is only a name, and calling an unknown one yields an
//! [`Value::Object`] that records the call. Arrays are converted to `f64` (bool, int, uint and
//! float dtypes of 1 to 8 bytes, either byte order, C or Fortran order).

use std::collections::HashMap;
use std::path::Path;

use crate::IoError;

/// A decoded pickle value.
#[derive(Debug, Clone, PartialEq)]
pub enum Value {
    /// `None`.
    None,
    /// `True` / `False`.
    Bool(bool),
    /// An integer that fits 64 bits.
    Int(i64),
    /// A float.
    Float(f64),
    /// A text string (Python 2 `str` is decoded as latin-1).
    Str(String),
    /// `bytes` / `bytearray`.
    Bytes(Vec<u8>),
    /// A list.
    List(Vec<Value>),
    /// A tuple.
    Tuple(Vec<Value>),
    /// A set or frozenset.
    Set(Vec<Value>),
    /// A dict, in insertion order.
    Dict(Vec<(Value, Value)>),
    /// A numpy array.
    Array(NdArray),
    /// A global name that was not called (e.g. a class).
    Global(String, String),
    /// Anything else: the result of calling `callable(args)`, then `BUILD` with `state`.
    Object {
        /// What was called (usually a [`Value::Global`]).
        callable: Box<Value>,
        /// The call's arguments.
        args: Box<Value>,
        /// The `BUILD` state, if any.
        state: Option<Box<Value>>,
    },
}

/// A numpy array converted to `f64`, in C (row-major) order.
#[derive(Debug, Clone, PartialEq)]
pub struct NdArray {
    /// Dimensions.
    pub shape: Vec<usize>,
    /// Elements, row-major; `shape.iter().product()` of them.
    pub data: Vec<f64>,
    /// The numpy dtype string, e.g. `f8`, `f4`, `i8`.
    pub dtype: String,
}

impl Value {
    /// Value of a dict entry whose key is the string `key`.
    pub fn get(&self, key: &str) -> Option<&Value> {
        match self {
            Value::Dict(items) => items
                .iter()
                .find(|(k, _)| matches!(k, Value::Str(s) if s == key))
                .map(|(_, v)| v),
            _ => None,
        }
    }

    /// `true` for `None`.
    pub fn is_none(&self) -> bool {
        matches!(self, Value::None)
    }

    /// A number (int, float or bool) as `f64`.
    pub fn as_f64(&self) -> Option<f64> {
        match self {
            Value::Int(i) => Some(*i as f64),
            Value::Float(f) => Some(*f),
            Value::Bool(b) => Some(*b as u8 as f64),
            Value::Array(a) if a.data.len() == 1 => Some(a.data[0]),
            _ => None,
        }
    }

    /// Numbers of an array, or of a (nested) list/tuple of numbers, flattened row-major, with
    /// the shape.
    pub fn as_f64_array(&self) -> Option<(Vec<usize>, Vec<f64>)> {
        match self {
            Value::Array(a) => Some((a.shape.clone(), a.data.clone())),
            Value::List(items) | Value::Tuple(items) => {
                if let Some(v) = items
                    .iter()
                    .map(Value::as_f64)
                    .collect::<Option<Vec<f64>>>()
                {
                    return Some((vec![v.len()], v));
                }
                let subs: Vec<(Vec<usize>, Vec<f64>)> = items
                    .iter()
                    .map(Value::as_f64_array)
                    .collect::<Option<_>>()?;
                let inner = subs.first().map(|s| s.0.clone()).unwrap_or_default();
                if subs.iter().any(|s| s.0 != inner) {
                    return None;
                }
                let mut shape = vec![subs.len()];
                shape.extend(inner);
                Some((shape, subs.into_iter().flat_map(|s| s.1).collect()))
            }
            other => other.as_f64().map(|v| (vec![], vec![v])),
        }
    }
}

/// Reads and decodes a pickle file; errors name the file.
pub fn read_pickle(path: &Path) -> Result<Value, IoError> {
    let bytes = std::fs::read(path).map_err(|e| IoError::os(path, e))?;
    parse_pickle(&bytes).map_err(|e| IoError::malformed(path, format!("pickle: {e}")))
}

type Id = usize;

#[derive(Debug, Clone)]
enum Node {
    None,
    Bool(bool),
    Int(i64),
    Float(f64),
    Str(String),
    /// Python 2 `str` (raw bytes): text when used as text, bytes when used as an array buffer.
    Str8(Vec<u8>),
    Bytes(Vec<u8>),
    List(Vec<Id>),
    Tuple(Vec<Id>),
    Set(Vec<Id>),
    Dict(Vec<(Id, Id)>),
    Global(String, String),
    Dtype {
        descr: String,
        endian: u8,
    },
    Array(Option<NdArray>),
    Object {
        callable: Id,
        args: Id,
        state: Option<Id>,
    },
}

struct Vm<'a> {
    b: &'a [u8],
    pos: usize,
    heap: Vec<Node>,
    stack: Vec<Id>,
    marks: Vec<usize>,
    memo: HashMap<u64, Id>,
}

const MAX_DEPTH: usize = 200;

impl<'a> Vm<'a> {
    fn take(&mut self, n: usize) -> Result<&'a [u8], String> {
        let end = self
            .pos
            .checked_add(n)
            .filter(|&e| e <= self.b.len())
            .ok_or_else(|| format!("truncated at byte {}", self.pos))?;
        let s = &self.b[self.pos..end];
        self.pos = end;
        Ok(s)
    }
    fn u8(&mut self) -> Result<u8, String> {
        Ok(self.take(1)?[0])
    }
    fn u16(&mut self) -> Result<u16, String> {
        let s = self.take(2)?;
        Ok(u16::from_le_bytes([s[0], s[1]]))
    }
    fn u32(&mut self) -> Result<u32, String> {
        let s = self.take(4)?;
        Ok(u32::from_le_bytes([s[0], s[1], s[2], s[3]]))
    }
    fn u64(&mut self) -> Result<u64, String> {
        let s = self.take(8)?;
        let mut a = [0u8; 8];
        a.copy_from_slice(s);
        Ok(u64::from_le_bytes(a))
    }
    fn line(&mut self) -> Result<&'a str, String> {
        let rest = &self.b[self.pos..];
        let n = rest
            .iter()
            .position(|&c| c == b'\n')
            .ok_or("unterminated text line")?;
        let s = std::str::from_utf8(&rest[..n]).map_err(|_| "text line is not UTF-8")?;
        self.pos += n + 1;
        Ok(s.trim_end_matches('\r'))
    }
    fn push(&mut self, n: Node) {
        self.heap.push(n);
        self.stack.push(self.heap.len() - 1);
    }
    fn pop(&mut self) -> Result<Id, String> {
        if self.marks.last().is_some_and(|&m| self.stack.len() <= m) {
            return Err("stack underflow (past a mark)".into());
        }
        self.stack.pop().ok_or_else(|| "stack underflow".into())
    }
    fn top(&self) -> Result<Id, String> {
        self.stack
            .last()
            .copied()
            .ok_or_else(|| "empty stack".into())
    }
    fn pop_mark(&mut self) -> Result<Vec<Id>, String> {
        let m = self.marks.pop().ok_or("no mark on the stack")?;
        if m > self.stack.len() {
            return Err("corrupt mark".into());
        }
        Ok(self.stack.split_off(m))
    }
    fn text(&self, id: Id) -> Option<String> {
        match &self.heap[id] {
            Node::Str(s) => Some(s.clone()),
            Node::Str8(b) => Some(b.iter().map(|&c| c as char).collect()),
            _ => None,
        }
    }
    fn raw(&self, id: Id) -> Option<Vec<u8>> {
        match &self.heap[id] {
            Node::Bytes(b) | Node::Str8(b) => Some(b.clone()),
            // Python 3 reading Python 2 pickles with encoding='latin1' gives str buffers.
            Node::Str(s) => s.chars().map(|c| u8::try_from(c as u32).ok()).collect(),
            _ => None,
        }
    }
    fn items(&self, id: Id) -> Option<Vec<Id>> {
        match &self.heap[id] {
            Node::Tuple(v) | Node::List(v) => Some(v.clone()),
            _ => None,
        }
    }
    fn int(&self, id: Id) -> Option<i64> {
        match &self.heap[id] {
            Node::Int(i) => Some(*i),
            Node::Bool(b) => Some(*b as i64),
            _ => None,
        }
    }
    fn memo_put(&mut self, k: u64) -> Result<(), String> {
        let t = self.top()?;
        self.memo.insert(k, t);
        Ok(())
    }
    fn memo_get(&mut self, k: u64) -> Result<(), String> {
        let id = *self
            .memo
            .get(&k)
            .ok_or_else(|| format!("memo key {k} unset"))?;
        self.stack.push(id);
        Ok(())
    }

    fn dtype_of(&self, id: Id) -> Result<(String, u8), String> {
        match &self.heap[id] {
            Node::Dtype { descr, endian } => Ok((descr.clone(), *endian)),
            Node::Str(_) | Node::Str8(_) => {
                let s = self.text(id).unwrap_or_default();
                Ok((s, b'='))
            }
            other => Err(format!("expected a numpy dtype, found {other:?}")),
        }
    }

    fn array(
        &self,
        shape_id: Id,
        dtype_id: Id,
        fortran: bool,
        data_id: Id,
    ) -> Result<NdArray, String> {
        let shape: Vec<usize> = self
            .items(shape_id)
            .or_else(|| self.int(shape_id).map(|_| vec![shape_id]))
            .ok_or("array shape is not a tuple")?
            .iter()
            .map(|&i| {
                self.int(i)
                    .and_then(|v| usize::try_from(v).ok())
                    .ok_or("bad array dimension")
            })
            .collect::<Result<_, _>>()?;
        let (descr, endian) = self.dtype_of(dtype_id)?;
        let data = self
            .raw(data_id)
            .ok_or("array data is not a byte buffer (object arrays are not supported)")?;
        let values = decode_numbers(&descr, endian, &data)?;
        let n: usize = shape.iter().product();
        if values.len() != n {
            return Err(format!(
                "array of shape {shape:?} has {} elements of data",
                values.len()
            ));
        }
        let values = if fortran && shape.len() > 1 {
            to_c_order(&shape, &values)
        } else {
            values
        };
        Ok(NdArray {
            shape,
            data: values,
            dtype: descr,
        })
    }

    fn reduce(&mut self, f: Id, args: Id) -> Result<Node, String> {
        let (module, name) = match &self.heap[f] {
            Node::Global(m, n) => (m.as_str(), n.as_str()),
            _ => ("", ""),
        };
        let a = self.items(args).unwrap_or_default();
        let numpy_core = |m: &str, sub: &str| {
            m.strip_prefix("numpy.core.")
                .or_else(|| m.strip_prefix("numpy._core."))
                == Some(sub)
        };
        Ok(match (module, name) {
            (m, "_reconstruct") if numpy_core(m, "multiarray") => Node::Array(None),
            ("numpy", "dtype") => Node::Dtype {
                descr: a
                    .first()
                    .and_then(|&i| self.text(i))
                    .ok_or("numpy.dtype without a type string")?,
                endian: b'=',
            },
            ("_codecs", "encode") => {
                let s = a
                    .first()
                    .and_then(|&i| self.text(i))
                    .ok_or("bad _codecs.encode")?;
                let enc = a.get(1).and_then(|&i| self.text(i)).unwrap_or_default();
                if enc == "latin1" || enc == "latin-1" {
                    Node::Bytes(
                        s.chars()
                            .map(|c| u8::try_from(c as u32).map_err(|_| "non-latin1 char"))
                            .collect::<Result<_, _>>()?,
                    )
                } else {
                    Node::Bytes(s.into_bytes())
                }
            }
            (m, "scalar") if numpy_core(m, "multiarray") => {
                let (&d, &buf) = (
                    a.first().ok_or("bad scalar")?,
                    a.get(1).ok_or("bad scalar")?,
                );
                let (descr, endian) = self.dtype_of(d)?;
                let raw = self.raw(buf).ok_or("numpy scalar without data")?;
                let v = decode_numbers(&descr, endian, &raw)?;
                let x = *v.first().ok_or("empty numpy scalar")?;
                if descr.starts_with('f') {
                    Node::Float(x)
                } else if descr.starts_with('b') {
                    Node::Bool(x != 0.0)
                } else {
                    Node::Int(x as i64)
                }
            }
            (m, "_frombuffer") if numpy_core(m, "numeric") => {
                let g = |k: usize| a.get(k).copied().ok_or("bad _frombuffer call");
                let order = self.text(g(3)?).unwrap_or_default();
                Node::Array(Some(self.array(g(2)?, g(1)?, order == "F", g(0)?)?))
            }
            ("collections", "OrderedDict") | ("builtins" | "__builtin__", "dict") => {
                Node::Dict(Vec::new())
            }
            ("builtins" | "__builtin__", "set" | "frozenset") => match a.first() {
                Some(&i) => Node::Set(self.items(i).unwrap_or_default()),
                None => Node::Set(Vec::new()),
            },
            ("builtins" | "__builtin__", "bytearray" | "bytes") => match a.first() {
                Some(&i) => Node::Bytes(self.raw(i).unwrap_or_default()),
                None => Node::Bytes(Vec::new()),
            },
            _ => Node::Object {
                callable: f,
                args,
                state: None,
            },
        })
    }

    fn build(&mut self, obj: Id, state: Id) -> Result<(), String> {
        match &self.heap[obj] {
            Node::Array(_) => {
                let s = self.items(state).ok_or("array state is not a tuple")?;
                // (version, shape, dtype, is_fortran, data), or the old form without version.
                let s = if s.len() == 5 { &s[1..] } else { &s[..] };
                if s.len() != 4 {
                    return Err("unexpected numpy array state".into());
                }
                let fortran = self.int(s[2]).unwrap_or(0) != 0;
                let arr = self.array(s[0], s[1], fortran, s[3])?;
                self.heap[obj] = Node::Array(Some(arr));
            }
            Node::Dtype { descr, .. } => {
                let descr = descr.clone();
                let s = self.items(state).ok_or("dtype state is not a tuple")?;
                let endian = s
                    .get(1)
                    .and_then(|&i| self.text(i))
                    .and_then(|t| t.bytes().next())
                    .unwrap_or(b'=');
                self.heap[obj] = Node::Dtype { descr, endian };
            }
            Node::Dict(_) => {
                if let Node::Dict(extra) = self.heap[state].clone()
                    && let Node::Dict(items) = &mut self.heap[obj]
                {
                    items.extend(extra);
                }
            }
            Node::Object { .. } => {
                if let Node::Object { state: s, .. } = &mut self.heap[obj] {
                    *s = Some(state);
                }
            }
            other => return Err(format!("BUILD on {other:?}")),
        }
        Ok(())
    }

    fn run(&mut self) -> Result<Id, String> {
        loop {
            let op = self.u8()?;
            match op {
                0x80 => {
                    let p = self.u8()?;
                    if p > 5 {
                        return Err(format!("unsupported pickle protocol {p}"));
                    }
                }
                0x95 => {
                    self.u64()?;
                }
                b'.' => return self.pop(),
                b'(' => self.marks.push(self.stack.len()),
                b'0' => {
                    self.pop()?;
                }
                b'1' => {
                    self.pop_mark()?;
                }
                b'2' => {
                    let t = self.top()?;
                    self.stack.push(t);
                }
                b'N' => self.push(Node::None),
                0x88 => self.push(Node::Bool(true)),
                0x89 => self.push(Node::Bool(false)),
                b'I' => {
                    let l = self.line()?;
                    let n = match l {
                        "01" => Node::Bool(true),
                        "00" => Node::Bool(false),
                        s => Node::Int(s.parse().map_err(|_| format!("bad INT `{s}`"))?),
                    };
                    self.push(n);
                }
                b'L' => {
                    let l = self.line()?.trim_end_matches('L');
                    let v = l.parse().map_err(|_| format!("LONG `{l}` too large"))?;
                    self.push(Node::Int(v));
                }
                b'J' => {
                    let v = self.u32()? as i32;
                    self.push(Node::Int(v as i64));
                }
                b'K' => {
                    let v = self.u8()?;
                    self.push(Node::Int(v as i64));
                }
                b'M' => {
                    let v = self.u16()?;
                    self.push(Node::Int(v as i64));
                }
                0x8a | 0x8b => {
                    let n = if op == 0x8a {
                        self.u8()? as usize
                    } else {
                        self.u32()? as usize
                    };
                    let s = self.take(n)?;
                    if n > 8 {
                        return Err("integer wider than 64 bits".into());
                    }
                    let neg = s.last().is_some_and(|&b| b & 0x80 != 0);
                    let mut a = [if neg { 0xff } else { 0 }; 8];
                    a[..n].copy_from_slice(s);
                    self.push(Node::Int(i64::from_le_bytes(a)));
                }
                b'F' => {
                    let l = self.line()?;
                    let v = l.parse().map_err(|_| format!("bad FLOAT `{l}`"))?;
                    self.push(Node::Float(v));
                }
                b'G' => {
                    let s = self.take(8)?;
                    let mut a = [0u8; 8];
                    a.copy_from_slice(s);
                    self.push(Node::Float(f64::from_be_bytes(a)));
                }
                b'S' => {
                    let l = self.line()?;
                    let q = l
                        .strip_prefix('\'')
                        .and_then(|s| s.strip_suffix('\''))
                        .or_else(|| l.strip_prefix('"').and_then(|s| s.strip_suffix('"')))
                        .ok_or("bad STRING")?;
                    self.push(Node::Str8(q.as_bytes().to_vec()));
                }
                b'V' => {
                    let l = self.line()?.to_string();
                    self.push(Node::Str(l));
                }
                b'T' | b'U' => {
                    let n = if op == b'T' {
                        self.u32()? as usize
                    } else {
                        self.u8()? as usize
                    };
                    let s = self.take(n)?.to_vec();
                    self.push(Node::Str8(s));
                }
                b'X' | 0x8c | 0x8d => {
                    let n = match op {
                        b'X' => self.u32()? as usize,
                        0x8c => self.u8()? as usize,
                        _ => usize::try_from(self.u64()?).map_err(|_| "string too long")?,
                    };
                    let s = self.take(n)?;
                    let s = std::str::from_utf8(s).map_err(|_| "string is not UTF-8")?;
                    self.push(Node::Str(s.to_string()));
                }
                b'B' | b'C' | 0x8e | 0x96 => {
                    let n = match op {
                        b'B' => self.u32()? as usize,
                        b'C' => self.u8()? as usize,
                        _ => usize::try_from(self.u64()?).map_err(|_| "bytes too long")?,
                    };
                    let s = self.take(n)?.to_vec();
                    self.push(Node::Bytes(s));
                }
                b']' => self.push(Node::List(Vec::new())),
                b')' => self.push(Node::Tuple(Vec::new())),
                b'}' => self.push(Node::Dict(Vec::new())),
                0x8f => self.push(Node::Set(Vec::new())),
                b'l' => {
                    let v = self.pop_mark()?;
                    self.push(Node::List(v));
                }
                b't' => {
                    let v = self.pop_mark()?;
                    self.push(Node::Tuple(v));
                }
                0x91 => {
                    let v = self.pop_mark()?;
                    self.push(Node::Set(v));
                }
                0x85..=0x87 => {
                    let n = (op - 0x84) as usize;
                    if self.stack.len() < n {
                        return Err("stack underflow".into());
                    }
                    let v = self.stack.split_off(self.stack.len() - n);
                    self.push(Node::Tuple(v));
                }
                b'd' => {
                    let v = self.pop_mark()?;
                    if !v.len().is_multiple_of(2) {
                        return Err("odd number of items for DICT".into());
                    }
                    let pairs = v.chunks_exact(2).map(|c| (c[0], c[1])).collect();
                    self.push(Node::Dict(pairs));
                }
                b'a' => {
                    let v = self.pop()?;
                    let l = self.top()?;
                    match &mut self.heap[l] {
                        Node::List(items) => items.push(v),
                        _ => return Err("APPEND to a non-list".into()),
                    }
                }
                b'e' => {
                    let v = self.pop_mark()?;
                    let l = self.top()?;
                    match &mut self.heap[l] {
                        Node::List(items) => items.extend(v),
                        _ => return Err("APPENDS to a non-list".into()),
                    }
                }
                0x90 => {
                    let v = self.pop_mark()?;
                    let l = self.top()?;
                    match &mut self.heap[l] {
                        Node::Set(items) => items.extend(v),
                        _ => return Err("ADDITEMS to a non-set".into()),
                    }
                }
                b's' | b'u' => {
                    let v = if op == b's' {
                        let v = self.pop()?;
                        let k = self.pop()?;
                        vec![k, v]
                    } else {
                        self.pop_mark()?
                    };
                    if !v.len().is_multiple_of(2) {
                        return Err("odd number of items for SETITEMS".into());
                    }
                    let d = self.top()?;
                    match &mut self.heap[d] {
                        Node::Dict(items) => items.extend(v.chunks_exact(2).map(|c| (c[0], c[1]))),
                        _ => return Err("SETITEM on a non-dict".into()),
                    }
                }
                b'c' => {
                    let m = self.line()?.to_string();
                    let n = self.line()?.to_string();
                    self.push(Node::Global(m, n));
                }
                0x93 => {
                    let n = self.pop()?;
                    let m = self.pop()?;
                    let (m, n) = (
                        self.text(m).ok_or("STACK_GLOBAL needs strings")?,
                        self.text(n).ok_or("STACK_GLOBAL needs strings")?,
                    );
                    self.push(Node::Global(m, n));
                }
                b'R' => {
                    let args = self.pop()?;
                    let f = self.pop()?;
                    let n = self.reduce(f, args)?;
                    self.push(n);
                }
                0x81 => {
                    let args = self.pop()?;
                    let cls = self.pop()?;
                    let n = self.reduce(cls, args)?;
                    self.push(n);
                }
                0x92 => {
                    let _kwargs = self.pop()?;
                    let args = self.pop()?;
                    let cls = self.pop()?;
                    let n = self.reduce(cls, args)?;
                    self.push(n);
                }
                b'b' => {
                    let state = self.pop()?;
                    let obj = self.top()?;
                    self.build(obj, state)?;
                }
                b'p' => {
                    let l = self.line()?;
                    let k = l.parse().map_err(|_| format!("bad PUT `{l}`"))?;
                    self.memo_put(k)?;
                }
                b'q' => {
                    let k = self.u8()? as u64;
                    self.memo_put(k)?;
                }
                b'r' => {
                    let k = self.u32()? as u64;
                    self.memo_put(k)?;
                }
                0x94 => {
                    let k = self.memo.len() as u64;
                    self.memo_put(k)?;
                }
                b'g' => {
                    let l = self.line()?;
                    let k = l.parse().map_err(|_| format!("bad GET `{l}`"))?;
                    self.memo_get(k)?;
                }
                b'h' => {
                    let k = self.u8()? as u64;
                    self.memo_get(k)?;
                }
                b'j' => {
                    let k = self.u32()? as u64;
                    self.memo_get(k)?;
                }
                other => {
                    return Err(format!(
                        "unsupported pickle opcode 0x{other:02x} at byte {}",
                        self.pos - 1
                    ));
                }
            }
        }
    }

    fn value(&self, id: Id, depth: usize) -> Result<Value, String> {
        if depth > MAX_DEPTH {
            return Err("nesting too deep (or a cycle)".into());
        }
        let many = |v: &[Id]| -> Result<Vec<Value>, String> {
            v.iter().map(|&i| self.value(i, depth + 1)).collect()
        };
        Ok(match &self.heap[id] {
            Node::None => Value::None,
            Node::Bool(b) => Value::Bool(*b),
            Node::Int(i) => Value::Int(*i),
            Node::Float(f) => Value::Float(*f),
            Node::Str(s) => Value::Str(s.clone()),
            Node::Str8(_) => Value::Str(self.text(id).unwrap_or_default()),
            Node::Bytes(b) => Value::Bytes(b.clone()),
            Node::List(v) => Value::List(many(v)?),
            Node::Tuple(v) => Value::Tuple(many(v)?),
            Node::Set(v) => Value::Set(many(v)?),
            Node::Dict(kv) => Value::Dict(
                kv.iter()
                    .map(|&(k, v)| Ok((self.value(k, depth + 1)?, self.value(v, depth + 1)?)))
                    .collect::<Result<_, String>>()?,
            ),
            Node::Global(m, n) => Value::Global(m.clone(), n.clone()),
            Node::Dtype { descr, .. } => Value::Str(descr.clone()),
            Node::Array(Some(a)) => Value::Array(a.clone()),
            Node::Array(None) => return Err("numpy array without BUILD state".into()),
            Node::Object {
                callable,
                args,
                state,
            } => Value::Object {
                callable: Box::new(self.value(*callable, depth + 1)?),
                args: Box::new(self.value(*args, depth + 1)?),
                state: match state {
                    Some(s) => Some(Box::new(self.value(*s, depth + 1)?)),
                    None => None,
                },
            },
        })
    }
}

/// Decodes packed numbers of a numpy dtype (`f8`, `<f4`, `i8`, `u1`, `b1`, ...).
fn decode_numbers(descr: &str, endian: u8, data: &[u8]) -> Result<Vec<f64>, String> {
    let mut d = descr.as_bytes();
    let mut big = endian == b'>';
    if let Some(&c) = d.first()
        && matches!(c, b'<' | b'>' | b'=' | b'|')
    {
        big = c == b'>';
        d = &d[1..];
    }
    let kind = *d.first().ok_or("empty dtype")?;
    let size: usize = std::str::from_utf8(&d[1..])
        .ok()
        .and_then(|s| s.parse().ok())
        .ok_or_else(|| format!("unsupported numpy dtype `{descr}`"))?;
    if !matches!(
        (kind, size),
        (b'f', 2 | 4 | 8) | (b'i' | b'u', 1 | 2 | 4 | 8) | (b'b', 1)
    ) {
        return Err(format!("unsupported numpy dtype `{descr}`"));
    }
    if !data.len().is_multiple_of(size) {
        return Err(format!(
            "{} data bytes are not a whole number of `{descr}`",
            data.len()
        ));
    }
    Ok(data
        .chunks_exact(size)
        .map(|c| {
            let mut a = [0u8; 8];
            a[..size].copy_from_slice(c);
            if big {
                a[..size].reverse();
            }
            match (kind, size) {
                (b'f', 2) => f16_to_f64(u16::from_le_bytes([a[0], a[1]])),
                (b'f', 4) => f32::from_le_bytes([a[0], a[1], a[2], a[3]]) as f64,
                (b'f', _) => f64::from_le_bytes(a),
                (b'u', _) | (b'b', _) => u64::from_le_bytes(a) as f64,
                _ => {
                    // Sign-extend.
                    let shift = 64 - 8 * size as u32;
                    ((i64::from_le_bytes(a) << shift) >> shift) as f64
                }
            }
        })
        .collect())
}

fn f16_to_f64(h: u16) -> f64 {
    let s = if h & 0x8000 != 0 { -1.0 } else { 1.0 };
    let e = ((h >> 10) & 0x1f) as i32;
    let m = (h & 0x3ff) as f64;
    match e {
        0 => s * m * 2f64.powi(-24),
        31 if m == 0.0 => s * f64::INFINITY,
        31 => f64::NAN,
        _ => s * (1.0 + m / 1024.0) * 2f64.powi(e - 15),
    }
}

/// Reorders Fortran-order (column-major) data to C order.
fn to_c_order(shape: &[usize], f: &[f64]) -> Vec<f64> {
    let n = f.len();
    let mut out = vec![0.0; n];
    let mut idx = vec![0usize; shape.len()];
    for slot in out.iter_mut() {
        // Fortran offset of the current C-order multi-index.
        let mut off = 0;
        let mut stride = 1;
        for (k, &i) in idx.iter().enumerate() {
            off += i * stride;
            stride *= shape[k];
        }
        *slot = f[off];
        for k in (0..shape.len()).rev() {
            idx[k] += 1;
            if idx[k] < shape[k] {
                break;
            }
            idx[k] = 0;
        }
    }
    out
}

/// Decodes a pickle held in memory.
pub fn parse_pickle(bytes: &[u8]) -> Result<Value, String> {
    let mut vm = Vm {
        b: bytes,
        pos: 0,
        heap: Vec::new(),
        stack: Vec::new(),
        marks: Vec::new(),
        memo: HashMap::new(),
    };
    let root = vm.run()?;
    vm.value(root, 0)
}
