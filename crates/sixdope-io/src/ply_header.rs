//! The PLY header (`ply`, `format`, `element`, `property`, `end_header`), parsed once for both
//! PLY readers: meshes ([`crate::mesh::read_ply`]) and Gaussian splats
//! ([`crate::gaussian_ply::read_gaussian_ply`]).

/// A PLY scalar property type.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) enum Scalar {
    I8,
    U8,
    I16,
    U16,
    I32,
    U32,
    F32,
    F64,
}

impl Scalar {
    /// The type named in a `property` header line (`float`, `uchar`, `int32`, ...).
    pub(crate) fn parse(s: &str) -> Option<Self> {
        Some(match s {
            "char" | "int8" => Scalar::I8,
            "uchar" | "uint8" => Scalar::U8,
            "short" | "int16" => Scalar::I16,
            "ushort" | "uint16" => Scalar::U16,
            "int" | "int32" => Scalar::I32,
            "uint" | "uint32" => Scalar::U32,
            "float" | "float32" => Scalar::F32,
            "double" | "float64" => Scalar::F64,
            _ => return None,
        })
    }
    /// Bytes of one value in a binary body.
    pub(crate) fn size(self) -> usize {
        match self {
            Scalar::I8 | Scalar::U8 => 1,
            Scalar::I16 | Scalar::U16 => 2,
            Scalar::I32 | Scalar::U32 | Scalar::F32 => 4,
            Scalar::F64 => 8,
        }
    }
    pub(crate) fn is_float(self) -> bool {
        matches!(self, Scalar::F32 | Scalar::F64)
    }
    /// Decodes one little-endian value from the first [`Scalar::size`] bytes of `b`.
    pub(crate) fn decode_le(self, b: &[u8]) -> f64 {
        match self {
            Scalar::I8 => b[0] as i8 as f64,
            Scalar::U8 => b[0] as f64,
            Scalar::I16 => i16::from_le_bytes([b[0], b[1]]) as f64,
            Scalar::U16 => u16::from_le_bytes([b[0], b[1]]) as f64,
            Scalar::I32 => i32::from_le_bytes([b[0], b[1], b[2], b[3]]) as f64,
            Scalar::U32 => u32::from_le_bytes([b[0], b[1], b[2], b[3]]) as f64,
            Scalar::F32 => f32::from_le_bytes([b[0], b[1], b[2], b[3]]) as f64,
            Scalar::F64 => f64::from_le_bytes([b[0], b[1], b[2], b[3], b[4], b[5], b[6], b[7]]),
        }
    }
}

/// One `property` line: a scalar (name, type) or a list (name, count type, item type).
#[derive(Debug, Clone)]
pub(crate) enum Prop {
    /// `property TYPE NAME`.
    Scalar(String, Scalar),
    /// `property list COUNT_TYPE ITEM_TYPE NAME`.
    List(String, Scalar, Scalar),
}

/// One `element` with its properties, in file order.
#[derive(Debug, Clone)]
pub(crate) struct Element {
    /// `vertex`, `face`, ...
    pub(crate) name: String,
    /// Number of records.
    pub(crate) count: usize,
    /// Properties in record order.
    pub(crate) props: Vec<Prop>,
}

/// Body encoding named by the `format` line.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) enum Encoding {
    /// `ascii`.
    Ascii,
    /// `binary_little_endian`.
    Le,
    /// `binary_big_endian`.
    Be,
}

/// A parsed PLY header.
#[derive(Debug, Clone)]
pub(crate) struct Header {
    /// Body encoding.
    pub(crate) encoding: Encoding,
    /// Elements in file order.
    pub(crate) elements: Vec<Element>,
    /// Byte offset of the body (just after the `end_header` line).
    pub(crate) body: usize,
}

impl Header {
    /// Parses the header at the start of `bytes`; the error says what is wrong (without a path).
    pub(crate) fn parse(bytes: &[u8]) -> Result<Self, String> {
        const END: &[u8] = b"end_header";
        let end = bytes
            .windows(END.len())
            .position(|w| w == END)
            .ok_or("not a PLY file (no `end_header` line)")?;
        let mut body = end + END.len();
        while body < bytes.len() && bytes[body] != b'\n' {
            body += 1;
        }
        body += 1;
        let header = std::str::from_utf8(&bytes[..end]).map_err(|_| "PLY header is not text")?;
        let mut lines = header.lines().map(str::trim);
        if lines.next() != Some("ply") {
            return Err("not a PLY file (no `ply` magic line)".into());
        }
        let mut enc = None;
        let mut elements: Vec<Element> = Vec::new();
        for line in lines {
            let t: Vec<&str> = line.split_whitespace().collect();
            let bad = || format!("bad PLY header line `{line}`");
            match t.first().copied() {
                Some("format") => {
                    enc = Some(match t.get(1).copied() {
                        Some("ascii") => Encoding::Ascii,
                        Some("binary_little_endian") => Encoding::Le,
                        Some("binary_big_endian") => Encoding::Be,
                        _ => return Err(bad()),
                    })
                }
                Some("element") => {
                    let (Some(name), Some(count)) =
                        (t.get(1), t.get(2).and_then(|c| c.parse().ok()))
                    else {
                        return Err(bad());
                    };
                    elements.push(Element {
                        name: name.to_string(),
                        count,
                        props: Vec::new(),
                    });
                }
                Some("property") => {
                    let el = elements.last_mut().ok_or_else(bad)?;
                    let prop = if t.get(1) == Some(&"list") {
                        match (
                            t.get(2).and_then(|s| Scalar::parse(s)),
                            t.get(3).and_then(|s| Scalar::parse(s)),
                            t.get(4),
                        ) {
                            (Some(c), Some(i), Some(n)) => Prop::List(n.to_string(), c, i),
                            _ => return Err(bad()),
                        }
                    } else {
                        match (t.get(1).and_then(|s| Scalar::parse(s)), t.get(2)) {
                            (Some(ty), Some(n)) => Prop::Scalar(n.to_string(), ty),
                            _ => return Err(bad()),
                        }
                    };
                    el.props.push(prop);
                }
                Some("comment") | Some("obj_info") | None => {}
                Some(_) => return Err(bad()),
            }
        }
        let encoding = enc.ok_or("PLY header has no `format` line")?;
        Ok(Self {
            encoding,
            elements,
            body: body.min(bytes.len()),
        })
    }
}
