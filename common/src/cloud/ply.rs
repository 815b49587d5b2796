//! PLY point clouds: ascii and binary little-endian, vertex x/y/z as float or
//! double, any other element or property skipped. `obj_info num_cols W` and
//! `obj_info num_rows H` (as PCL writes them) mark an organised cloud; PCL writes
//! `num_rows 1` for an unorganised one, so a single row reads as unorganised.

use std::str::SplitAsciiWhitespace;

use super::{Cloud, OrganizedCloud};

/// Bigger than any header a point-cloud tool writes; stops a scan through a
/// binary file that has no header end.
const MAX_HEADER_BYTES: usize = 1 << 20;
/// 4096 × 4096 and then some; anything larger is a corrupt count, not a camera.
const MAX_POINTS: u64 = 50_000_000;

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PlyError {
    #[error("not a PLY file: it does not start with a `ply` line")]
    BadMagic,
    #[error("PLY header has no `end_header` line within its first {limit} bytes")]
    UnterminatedHeader { limit: usize },
    #[error("PLY header line {line}: {message}")]
    BadHeader { line: usize, message: String },
    #[error(
        "unsupported PLY format `{0}`: only `ascii 1.0` and `binary_little_endian 1.0` are read"
    )]
    UnsupportedFormat(String),
    #[error("PLY file has no `vertex` element")]
    MissingVertices,
    #[error("PLY vertex element has no `{0}` property")]
    MissingCoordinate(&'static str),
    #[error("PLY vertex property `{name}` is `{ty}`; coordinates must be float or double")]
    CoordinateType { name: String, ty: String },
    #[error("PLY {what} is {value}, more than the limit of {limit}")]
    TooLarge {
        what: &'static str,
        value: u64,
        limit: u64,
    },
    #[error(
        "PLY body ends early: element `{element}` has {count} items but the data stops at item {index}"
    )]
    Truncated {
        element: String,
        index: u64,
        count: u64,
    },
    #[error("PLY element `{element}` item {index}: {message}")]
    BadValue {
        element: String,
        index: u64,
        message: String,
    },
    #[error("PLY obj_info gives {cols} × {rows} points but the vertex element has {vertices}")]
    CountMismatch { cols: u64, rows: u64, vertices: u64 },
    #[error("PLY body has data after the last element declared in the header: {0}")]
    TrailingData(String),
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Format {
    Ascii,
    BinaryLittleEndian,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Scalar {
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
    fn parse(name: &str) -> Option<Scalar> {
        Some(match name {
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

    fn size(self) -> usize {
        match self {
            Scalar::I8 | Scalar::U8 => 1,
            Scalar::I16 | Scalar::U16 => 2,
            Scalar::I32 | Scalar::U32 | Scalar::F32 => 4,
            Scalar::F64 => 8,
        }
    }

    fn is_float(self) -> bool {
        matches!(self, Scalar::F32 | Scalar::F64)
    }

    /// `bytes` holds exactly `self.size()` bytes.
    fn decode_float(self, bytes: &[u8]) -> f32 {
        match self {
            Scalar::F64 => f64::from_le_bytes(bytes.try_into().unwrap_or([0; 8])) as f32,
            _ => f32::from_le_bytes(bytes.try_into().unwrap_or([0; 4])),
        }
    }

    /// A list length; `None` when negative. `bytes` holds exactly `self.size()` bytes.
    fn decode_count(self, bytes: &[u8]) -> Option<u64> {
        let b = |i: usize| bytes.get(i).copied().unwrap_or(0);
        match self {
            Scalar::U8 => Some(u64::from(b(0))),
            Scalar::I8 => u64::try_from(b(0) as i8).ok(),
            Scalar::U16 => Some(u64::from(u16::from_le_bytes([b(0), b(1)]))),
            Scalar::I16 => u64::try_from(i16::from_le_bytes([b(0), b(1)])).ok(),
            Scalar::U32 => Some(u64::from(u32::from_le_bytes([b(0), b(1), b(2), b(3)]))),
            Scalar::I32 => u64::try_from(i32::from_le_bytes([b(0), b(1), b(2), b(3)])).ok(),
            Scalar::F32 | Scalar::F64 => None,
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Kind {
    Scalar(Scalar),
    List { count: Scalar, item: Scalar },
}

#[derive(Debug, Clone)]
struct Element {
    name: String,
    count: u64,
    properties: Vec<(String, Kind)>,
}

impl Element {
    /// Byte offset and type of each property, and the bytes per item, when every
    /// property is a scalar.
    fn scalar_layout(&self) -> Option<(Vec<(usize, Scalar)>, usize)> {
        let mut offsets = Vec::with_capacity(self.properties.len());
        let mut stride = 0;
        for (_, kind) in &self.properties {
            match kind {
                Kind::Scalar(s) => {
                    offsets.push((stride, *s));
                    stride += s.size();
                }
                Kind::List { .. } => return None,
            }
        }
        Some((offsets, stride))
    }
}

#[derive(Debug)]
struct Header {
    format: Format,
    elements: Vec<Element>,
    vertex: usize,
    /// Property index of x, y and z within the vertex element.
    coords: [usize; 3],
    /// Rows and columns when the cloud is organised.
    grid: Option<(u32, u32)>,
    lines: usize,
}

impl Header {
    /// Which coordinate the vertex property `index` holds.
    fn axis_of(&self, index: usize) -> Option<usize> {
        self.coords.iter().position(|&c| c == index)
    }
}

/// Parses a PLY file into a cloud.
pub fn read_ply(bytes: &[u8]) -> Result<Cloud, PlyError> {
    let (header, body) = parse_header(bytes)?;
    let points = match header.format {
        Format::Ascii => read_ascii(&header, body)?,
        Format::BinaryLittleEndian => read_binary(&header, body)?,
    };
    Ok(match header.grid {
        Some((width, height)) => Cloud::Organized(OrganizedCloud {
            width,
            height,
            points,
        }),
        None => Cloud::Unorganized(points),
    })
}

/// Writes x/y/z as float, with PCL's `obj_info` grid lines for an organised cloud;
/// missing points stay NaN.
pub fn write_ply(cloud: &Cloud, binary: bool) -> Vec<u8> {
    let points = cloud.points();
    let mut out = String::from("ply\n");
    out += if binary {
        "format binary_little_endian 1.0\n"
    } else {
        "format ascii 1.0\n"
    };
    if let Cloud::Organized(c) = cloud {
        out += &format!(
            "obj_info num_cols {}\nobj_info num_rows {}\n",
            c.width, c.height
        );
    }
    out += &format!(
        "element vertex {}\nproperty float x\nproperty float y\nproperty float z\nend_header\n",
        points.len()
    );
    if binary {
        let mut bytes = out.into_bytes();
        bytes.reserve(points.len() * 12);
        for p in points {
            for c in p {
                bytes.extend_from_slice(&c.to_le_bytes());
            }
        }
        bytes
    } else {
        // Display of f32 is the shortest text that parses back to the same value.
        for [x, y, z] in points {
            out += &format!("{x} {y} {z}\n");
        }
        out.into_bytes()
    }
}

fn bad_header(line: usize, message: impl Into<String>) -> PlyError {
    PlyError::BadHeader {
        line,
        message: message.into(),
    }
}

fn parse_count(word: Option<&str>, line: usize, what: &str) -> Result<u64, PlyError> {
    let word = word.ok_or_else(|| bad_header(line, format!("{what} is missing")))?;
    word.parse().map_err(|_| {
        bad_header(
            line,
            format!("{what} `{word}` is not a non-negative integer"),
        )
    })
}

fn parse_header(bytes: &[u8]) -> Result<(Header, &[u8]), PlyError> {
    if !(bytes.starts_with(b"ply\n") || bytes.starts_with(b"ply\r\n")) {
        return Err(PlyError::BadMagic);
    }
    let mut pos = 0;
    let mut line_no = 0;
    let mut format = None;
    let mut elements: Vec<Element> = Vec::new();
    let (mut cols, mut rows) = (None, None);
    loop {
        let window = &bytes[pos..bytes.len().min(MAX_HEADER_BYTES)];
        let newline =
            window
                .iter()
                .position(|&b| b == b'\n')
                .ok_or(PlyError::UnterminatedHeader {
                    limit: MAX_HEADER_BYTES,
                })?;
        let raw = &window[..newline];
        pos += newline + 1;
        line_no += 1;
        let line = std::str::from_utf8(raw)
            .map_err(|_| bad_header(line_no, "is not text"))?
            .trim_end_matches('\r');
        let mut words = line.split_ascii_whitespace();
        match words.next() {
            None | Some("comment") => {}
            Some("ply") if line_no == 1 => {}
            Some("end_header") => break,
            Some("format") => {
                let name = words.next().unwrap_or("");
                let version = words.next().unwrap_or("");
                format = Some(match (name, version) {
                    ("ascii", "1.0") => Format::Ascii,
                    ("binary_little_endian", "1.0") => Format::BinaryLittleEndian,
                    _ => return Err(PlyError::UnsupportedFormat(format!("{name} {version}"))),
                });
            }
            Some("obj_info") => match words.next() {
                Some("num_cols") => cols = Some(parse_count(words.next(), line_no, "num_cols")?),
                Some("num_rows") => rows = Some(parse_count(words.next(), line_no, "num_rows")?),
                _ => {}
            },
            Some("element") => {
                let name = words
                    .next()
                    .ok_or_else(|| bad_header(line_no, "element has no name"))?;
                let count = parse_count(words.next(), line_no, "element count")?;
                elements.push(Element {
                    name: name.to_owned(),
                    count,
                    properties: Vec::new(),
                });
            }
            Some("property") => {
                let element = elements
                    .last_mut()
                    .ok_or_else(|| bad_header(line_no, "property before any element"))?;
                let scalar = |name: Option<&str>| {
                    let name = name.unwrap_or("");
                    Scalar::parse(name).ok_or_else(|| {
                        bad_header(line_no, format!("unknown property type `{name}`"))
                    })
                };
                let first = words.next();
                let kind = if first == Some("list") {
                    let count = scalar(words.next())?;
                    if count.is_float() {
                        return Err(bad_header(line_no, "list length type must be an integer"));
                    }
                    Kind::List {
                        count,
                        item: scalar(words.next())?,
                    }
                } else {
                    Kind::Scalar(scalar(first)?)
                };
                let name = words
                    .next()
                    .ok_or_else(|| bad_header(line_no, "property has no name"))?;
                element.properties.push((name.to_owned(), kind));
            }
            Some(other) => return Err(bad_header(line_no, format!("unknown keyword `{other}`"))),
        }
    }
    let format =
        format.ok_or_else(|| bad_header(line_no, "no `format` line before `end_header`"))?;
    let mut vertices = elements
        .iter()
        .enumerate()
        .filter(|(_, e)| e.name == "vertex");
    let (vertex, element) = vertices.next().ok_or(PlyError::MissingVertices)?;
    if vertices.next().is_some() {
        return Err(bad_header(line_no, "more than one `vertex` element"));
    }
    if element.count > MAX_POINTS {
        return Err(PlyError::TooLarge {
            what: "vertex count",
            value: element.count,
            limit: MAX_POINTS,
        });
    }
    let mut coords = [0; 3];
    for (axis, name) in ["x", "y", "z"].into_iter().enumerate() {
        let index = element
            .properties
            .iter()
            .position(|(n, _)| n == name)
            .ok_or(PlyError::MissingCoordinate(name))?;
        match element.properties[index].1 {
            Kind::Scalar(s) if s.is_float() => coords[axis] = index,
            Kind::Scalar(s) => {
                return Err(PlyError::CoordinateType {
                    name: name.to_owned(),
                    ty: format!("{s:?}").to_lowercase(),
                });
            }
            Kind::List { .. } => {
                return Err(PlyError::CoordinateType {
                    name: name.to_owned(),
                    ty: "list".to_owned(),
                });
            }
        }
    }
    let grid = match (cols, rows) {
        (Some(cols), Some(rows)) if rows > 1 => {
            let total = cols.saturating_mul(rows);
            if total > MAX_POINTS {
                return Err(PlyError::TooLarge {
                    what: "obj_info grid size",
                    value: total,
                    limit: MAX_POINTS,
                });
            }
            if total != element.count {
                return Err(PlyError::CountMismatch {
                    cols,
                    rows,
                    vertices: element.count,
                });
            }
            // Both fit in u32: their product is at most MAX_POINTS.
            Some((cols as u32, rows as u32))
        }
        _ => None,
    };
    let header = Header {
        format,
        elements,
        vertex,
        coords,
        grid,
        lines: line_no,
    };
    Ok((header, &bytes[pos..]))
}

fn read_binary(h: &Header, body: &[u8]) -> Result<Vec<[f32; 3]>, PlyError> {
    let mut pos = 0;
    let mut points = Vec::new();
    for (ei, e) in h.elements.iter().enumerate() {
        let is_vertex = ei == h.vertex;
        let truncated = |index: u64| PlyError::Truncated {
            element: e.name.clone(),
            index,
            count: e.count,
        };
        if let Some((offsets, stride)) = e.scalar_layout() {
            let available = (body.len() - pos) as u128;
            let needed = u128::from(e.count) * stride as u128;
            if needed > available {
                // stride > 0 here: a zero-stride element needs no bytes.
                return Err(truncated((available / stride as u128) as u64));
            }
            let needed = needed as usize;
            if is_vertex {
                let layout = h.coords.map(|c| offsets[c]);
                points.reserve_exact(e.count as usize);
                for item in body[pos..pos + needed].chunks_exact(stride) {
                    let coord = |axis: usize| {
                        let (offset, s) = layout[axis];
                        s.decode_float(&item[offset..offset + s.size()])
                    };
                    points.push([coord(0), coord(1), coord(2)]);
                }
            }
            pos += needed;
            continue;
        }
        for index in 0..e.count {
            let mut point = [f32::NAN; 3];
            for (pi, (_, kind)) in e.properties.iter().enumerate() {
                match *kind {
                    Kind::Scalar(s) => {
                        let bytes = body
                            .get(pos..pos + s.size())
                            .ok_or_else(|| truncated(index))?;
                        pos += s.size();
                        if is_vertex && let Some(axis) = h.axis_of(pi) {
                            point[axis] = s.decode_float(bytes);
                        }
                    }
                    Kind::List { count, item } => {
                        let bytes = body
                            .get(pos..pos + count.size())
                            .ok_or_else(|| truncated(index))?;
                        pos += count.size();
                        let n = count
                            .decode_count(bytes)
                            .ok_or_else(|| PlyError::BadValue {
                                element: e.name.clone(),
                                index,
                                message: "negative list length".to_owned(),
                            })?;
                        let len = usize::try_from(n)
                            .ok()
                            .and_then(|n| n.checked_mul(item.size()))
                            .filter(|&len| len <= body.len() - pos)
                            .ok_or_else(|| truncated(index))?;
                        pos += len;
                    }
                }
            }
            if is_vertex {
                points.push(point);
            }
        }
    }
    if pos < body.len() {
        return Err(PlyError::TrailingData(format!(
            "{} bytes",
            body.len() - pos
        )));
    }
    Ok(points)
}

/// Whitespace-separated words of an ascii body with the file line each is on.
struct Words<'a> {
    lines: std::str::Lines<'a>,
    current: SplitAsciiWhitespace<'a>,
    line: usize,
}

impl<'a> Words<'a> {
    /// The next word of item `index` of `e`.
    fn of(&mut self, e: &Element, index: u64) -> Result<&'a str, PlyError> {
        self.next().ok_or_else(|| PlyError::Truncated {
            element: e.name.clone(),
            index,
            count: e.count,
        })
    }

    fn next(&mut self) -> Option<&'a str> {
        loop {
            if let Some(word) = self.current.next() {
                return Some(word);
            }
            self.current = self.lines.next()?.split_ascii_whitespace();
            self.line += 1;
        }
    }
}

fn read_ascii(h: &Header, body: &[u8]) -> Result<Vec<[f32; 3]>, PlyError> {
    let text = std::str::from_utf8(body).map_err(|e| PlyError::BadValue {
        element: h
            .elements
            .first()
            .map(|e| e.name.clone())
            .unwrap_or_default(),
        index: 0,
        message: format!("ascii body is not text at byte {}", e.valid_up_to()),
    })?;
    let mut words = Words {
        lines: text.lines(),
        current: "".split_ascii_whitespace(),
        line: h.lines,
    };
    let mut points = Vec::new();
    for (ei, e) in h.elements.iter().enumerate() {
        let is_vertex = ei == h.vertex;
        for index in 0..e.count {
            let mut point = [f32::NAN; 3];
            for (pi, (_, kind)) in e.properties.iter().enumerate() {
                match *kind {
                    Kind::Scalar(s) => {
                        let w = words.of(e, index)?;
                        if is_vertex && let Some(axis) = h.axis_of(pi) {
                            let value = match s {
                                Scalar::F64 => w.parse::<f64>().map(|v| v as f32).ok(),
                                _ => w.parse::<f32>().ok(),
                            };
                            point[axis] = value.ok_or_else(|| PlyError::BadValue {
                                element: e.name.clone(),
                                index,
                                message: format!("`{w}` is not a number (line {})", words.line),
                            })?;
                        }
                    }
                    Kind::List { .. } => {
                        let w = words.of(e, index)?;
                        let n: u64 = w.parse().map_err(|_| PlyError::BadValue {
                            element: e.name.clone(),
                            index,
                            message: format!(
                                "list length `{w}` is not a non-negative integer (line {})",
                                words.line
                            ),
                        })?;
                        for _ in 0..n {
                            words.of(e, index)?;
                        }
                    }
                }
            }
            if is_vertex {
                points.push(point);
            }
        }
    }
    if let Some(extra) = words.next() {
        return Err(PlyError::TrailingData(format!(
            "`{extra}` on line {}",
            words.line
        )));
    }
    Ok(points)
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn same(a: &[[f32; 3]], b: &[[f32; 3]]) -> bool {
        a.len() == b.len()
            && a.iter()
                .flatten()
                .zip(b.iter().flatten())
                .all(|(x, y)| (x.is_nan() && y.is_nan()) || x.to_bits() == y.to_bits())
    }

    fn coordinate() -> impl Strategy<Value = f32> {
        prop_oneof![
            1 => Just(f32::NAN),
            8 => -10.0f32..10.0,
            1 => any::<f32>().prop_filter("finite", |v| v.is_finite()),
        ]
    }

    proptest! {
        #[test]
        fn organized_clouds_round_trip(
            width in 1u32..9,
            height in 2u32..7,
            binary: bool,
            seed in proptest::collection::vec(coordinate(), 3 * 64),
        ) {
            let n = (width * height) as usize;
            let points: Vec<[f32; 3]> = (0..n)
                .map(|i| [seed[3 * i], seed[3 * i + 1], seed[3 * i + 2]])
                .collect();
            let cloud = Cloud::Organized(OrganizedCloud { width, height, points: points.clone() });
            let back = read_ply(&write_ply(&cloud, binary)).unwrap();
            let organized = back.as_organized().unwrap();
            prop_assert_eq!((organized.width, organized.height), (width, height));
            prop_assert!(same(&organized.points, &points));
        }

        #[test]
        fn unorganized_clouds_round_trip(
            binary: bool,
            points in proptest::collection::vec([coordinate(), coordinate(), coordinate()], 0..50),
        ) {
            let back = read_ply(&write_ply(&Cloud::Unorganized(points.clone()), binary)).unwrap();
            prop_assert!(back.as_organized().is_none());
            prop_assert!(same(back.points(), &points));
        }
    }

    #[test]
    fn reads_a_pcl_style_ascii_file_with_extra_properties_and_elements() {
        let text = "ply\r\nformat ascii 1.0\r\ncomment PCL generated\r\nobj_info is_cloud 1\r\n\
            obj_info num_cols 2\r\nobj_info num_rows 2\r\n\
            element vertex 4\r\nproperty float x\r\nproperty float y\r\nproperty float z\r\nproperty uint rgb\r\n\
            element camera 1\r\nproperty float view_px\r\nproperty float focal\r\n\
            end_header\r\n\
            0 0 1 255\r\nnan nan nan 0\r\n-nan 1 2 3\r\n1.5 -2.5 3e-1 7\r\n0 570.3\r\n";
        let cloud = read_ply(text.as_bytes()).unwrap();
        let c = cloud.as_organized().unwrap();
        assert_eq!((c.width, c.height), (2, 2));
        assert_eq!(c.points[0], [0.0, 0.0, 1.0]);
        assert!(c.points[1].iter().all(|v| v.is_nan()));
        assert!(c.points[2][0].is_nan());
        assert_eq!(c.points[3], [1.5, -2.5, 0.3]);
    }

    fn binary_file(header: &str, body: &[u8]) -> Vec<u8> {
        let mut bytes = header.as_bytes().to_vec();
        bytes.extend_from_slice(body);
        bytes
    }

    #[test]
    fn reads_binary_doubles_after_an_element_with_lists() {
        let header = "ply\nformat binary_little_endian 1.0\n\
            element face 2\nproperty list uchar int vertex_indices\n\
            element vertex 2\nproperty uchar intensity\nproperty double z\nproperty double x\nproperty list ushort float normals\nproperty double y\n\
            end_header\n";
        let mut body = Vec::new();
        body.push(3);
        for i in 0..3i32 {
            body.extend_from_slice(&i.to_le_bytes());
        }
        body.push(0);
        for (x, y, z, normals) in [(0.25, -1.0, 2.0, 2u16), (1.0, 2.0, 3.0, 0)] {
            body.push(9);
            body.extend_from_slice(&f64::to_le_bytes(z));
            body.extend_from_slice(&f64::to_le_bytes(x));
            body.extend_from_slice(&normals.to_le_bytes());
            for _ in 0..normals {
                body.extend_from_slice(&1.0f32.to_le_bytes());
            }
            body.extend_from_slice(&f64::to_le_bytes(y));
        }
        let cloud = read_ply(&binary_file(header, &body)).unwrap();
        assert_eq!(
            cloud,
            Cloud::Unorganized(vec![[0.25, -1.0, 2.0], [1.0, 2.0, 3.0]])
        );
    }

    #[test]
    fn a_single_row_is_unorganized_as_pcl_writes_it() {
        let text = "ply\nformat ascii 1.0\nobj_info num_cols 2\nobj_info num_rows 1\n\
            element vertex 2\nproperty float x\nproperty float y\nproperty float z\nend_header\n1 2 3\n4 5 6\n";
        let cloud = read_ply(text.as_bytes()).unwrap();
        assert_eq!(
            cloud,
            Cloud::Unorganized(vec![[1.0, 2.0, 3.0], [4.0, 5.0, 6.0]])
        );
    }

    const XYZ: &str = "property float x\nproperty float y\nproperty float z\n";

    fn ascii(header_tail: &str, body: &str) -> Result<Cloud, PlyError> {
        read_ply(format!("ply\nformat ascii 1.0\n{header_tail}end_header\n{body}").as_bytes())
    }

    #[test]
    fn rejects_a_file_that_is_not_ply() {
        assert_eq!(read_ply(b"solid cube\n"), Err(PlyError::BadMagic));
        assert_eq!(read_ply(b""), Err(PlyError::BadMagic));
    }

    #[test]
    fn rejects_big_endian_and_unknown_versions() {
        let err = read_ply(b"ply\nformat binary_big_endian 1.0\nend_header\n").unwrap_err();
        assert_eq!(
            err,
            PlyError::UnsupportedFormat("binary_big_endian 1.0".into())
        );
        let err = read_ply(b"ply\nformat ascii 2.0\nend_header\n").unwrap_err();
        assert!(matches!(err, PlyError::UnsupportedFormat(_)));
    }

    #[test]
    fn rejects_a_header_without_end() {
        let err = read_ply(b"ply\nformat ascii 1.0\nelement vertex 1\n").unwrap_err();
        assert!(matches!(err, PlyError::UnterminatedHeader { .. }));
    }

    #[test]
    fn rejects_malformed_header_lines() {
        let err = ascii(&format!("element vertex many\n{XYZ}"), "").unwrap_err();
        assert!(matches!(err, PlyError::BadHeader { line: 3, .. }), "{err}");
        let err = ascii("property float x\n", "").unwrap_err();
        assert!(matches!(err, PlyError::BadHeader { line: 3, .. }), "{err}");
        let err = ascii("element vertex 1\nproperty quad x\n", "").unwrap_err();
        assert!(err.to_string().contains("quad"), "{err}");
        let err = ascii("frobnicate\n", "").unwrap_err();
        assert!(err.to_string().contains("frobnicate"), "{err}");
        let err =
            read_ply(format!("ply\nelement vertex 0\n{XYZ}end_header\n").as_bytes()).unwrap_err();
        assert!(err.to_string().contains("format"), "{err}");
    }

    #[test]
    fn rejects_missing_vertices_and_coordinates() {
        assert_eq!(
            ascii(
                "element face 0\nproperty list uchar int vertex_indices\n",
                ""
            ),
            Err(PlyError::MissingVertices)
        );
        assert_eq!(
            ascii(
                "element vertex 1\nproperty float x\nproperty float y\n",
                "1 2\n"
            ),
            Err(PlyError::MissingCoordinate("z"))
        );
        let err = ascii(
            "element vertex 1\nproperty float x\nproperty int y\nproperty float z\n",
            "1 2 3\n",
        )
        .unwrap_err();
        assert_eq!(
            err,
            PlyError::CoordinateType {
                name: "y".into(),
                ty: "i32".into()
            }
        );
    }

    #[test]
    fn rejects_truncated_bodies() {
        let err = ascii(&format!("element vertex 3\n{XYZ}"), "1 2 3\n4 5\n").unwrap_err();
        assert_eq!(
            err,
            PlyError::Truncated {
                element: "vertex".into(),
                index: 1,
                count: 3
            }
        );
        let header =
            format!("ply\nformat binary_little_endian 1.0\nelement vertex 2\n{XYZ}end_header\n");
        let err = read_ply(&binary_file(&header, &[0; 20])).unwrap_err();
        assert_eq!(
            err,
            PlyError::Truncated {
                element: "vertex".into(),
                index: 1,
                count: 2
            }
        );
        let header = format!(
            "ply\nformat binary_little_endian 1.0\nelement vertex 0\n{XYZ}element face 1\nproperty list uint int idx\nend_header\n"
        );
        let err = read_ply(&binary_file(&header, &u32::MAX.to_le_bytes())).unwrap_err();
        assert!(matches!(err, PlyError::Truncated { index: 0, .. }), "{err}");
    }

    #[test]
    fn rejects_a_grid_that_does_not_match_the_vertex_count() {
        let err = ascii(
            &format!("obj_info num_cols 4\nobj_info num_rows 3\nelement vertex 10\n{XYZ}"),
            "",
        )
        .unwrap_err();
        assert_eq!(
            err,
            PlyError::CountMismatch {
                cols: 4,
                rows: 3,
                vertices: 10
            }
        );
    }

    #[test]
    fn rejects_data_beyond_the_declared_counts() {
        let err = ascii(&format!("element vertex 1\n{XYZ}"), "1 2 3\n4 5 6\n").unwrap_err();
        assert!(matches!(err, PlyError::TrailingData(_)), "{err}");
        let header =
            format!("ply\nformat binary_little_endian 1.0\nelement vertex 1\n{XYZ}end_header\n");
        let err = read_ply(&binary_file(&header, &[0; 16])).unwrap_err();
        assert_eq!(err, PlyError::TrailingData("4 bytes".into()));
    }

    #[test]
    fn rejects_absurd_sizes_without_allocating_them() {
        let err = ascii(&format!("element vertex 1000000000000\n{XYZ}"), "").unwrap_err();
        assert!(
            matches!(
                err,
                PlyError::TooLarge {
                    what: "vertex count",
                    ..
                }
            ),
            "{err}"
        );
        let err = ascii(
            &format!("obj_info num_cols 4294967296\nobj_info num_rows 4294967296\nelement vertex 4\n{XYZ}"),
            "",
        )
        .unwrap_err();
        assert!(matches!(err, PlyError::TooLarge { .. }), "{err}");
        let header = format!(
            "ply\nformat binary_little_endian 1.0\nelement vertex 0\n{XYZ}element junk 18446744073709551615\nproperty double a\nend_header\n"
        );
        let err = read_ply(&binary_file(&header, &[0; 8])).unwrap_err();
        assert!(matches!(err, PlyError::Truncated { index: 1, .. }), "{err}");
    }

    #[test]
    fn rejects_bad_numbers_and_list_lengths() {
        let err = ascii(&format!("element vertex 1\n{XYZ}"), "1 two 3\n").unwrap_err();
        assert!(
            err.to_string().contains("`two`") && err.to_string().contains("line 8"),
            "{err}"
        );
        let header = format!(
            "ply\nformat binary_little_endian 1.0\nelement vertex 0\n{XYZ}element face 1\nproperty list char int idx\nend_header\n"
        );
        let err = read_ply(&binary_file(&header, &[0xff])).unwrap_err();
        assert!(err.to_string().contains("negative list length"), "{err}");
    }
}
