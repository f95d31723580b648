//! Reads what the runtime needs from an ONNX file without a runtime: `metadata_props` and the graph's input
//! and output tensors (name, element type, shape).
//!
//! Why our own reader: tract's `ort` backend implements no metadata API, and reading the file ourselves
//! gives one validation path for every backend, with byte offsets in the errors of a broken file. Only the
//! protobuf wire format is needed (ONNX's `onnx.proto3`: `ModelProto.graph` = 7, `metadata_props` = 14;
//! `GraphProto.input` = 11, `output` = 12; `ValueInfoProto.name` = 1, `type` = 2; `TypeProto.tensor_type` =
//! 1; `Tensor.elem_type` = 1, `shape` = 2; `TensorShapeProto.dim` = 1; `Dimension.dim_value` = 1,
//! `dim_param` = 2). Everything else is skipped.

use std::collections::BTreeMap;

/// One dimension of a graph tensor.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Dim {
    /// A fixed size.
    Fixed(i64),
    /// A named, dynamic size (for example `batch`).
    Symbolic(String),
    /// Not given.
    Unknown,
}

/// A graph input or output.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct TensorSpec {
    /// Its name.
    pub name: String,
    /// ONNX element type (1 = float32).
    pub elem_type: i32,
    /// Its shape, one entry per axis.
    pub shape: Vec<Dim>,
}

/// What [`read_model`] found.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct ModelFile {
    /// `metadata_props`, key to value.
    pub metadata: BTreeMap<String, String>,
    /// Graph inputs (initialisers listed as inputs by old exporters included).
    pub inputs: Vec<TensorSpec>,
    /// Graph outputs.
    pub outputs: Vec<TensorSpec>,
    /// `ir_version`, 0 when absent.
    pub ir_version: i64,
}

/// Why a file is not a readable ONNX model.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("not a readable ONNX model: {what} at byte {offset}")]
pub struct OnnxFileError {
    /// What was wrong.
    pub what: String,
    /// Byte offset in the file.
    pub offset: usize,
}

/// Parses an ONNX `ModelProto`.
pub fn read_model(bytes: &[u8]) -> Result<ModelFile, OnnxFileError> {
    if bytes.is_empty() {
        return Err(OnnxFileError {
            what: "the file is empty".into(),
            offset: 0,
        });
    }
    let mut model = ModelFile::default();
    let mut saw_graph = false;
    for field in Fields::new(bytes, 0) {
        let field = field?;
        match (field.number, field.value) {
            (1, Value::Varint(v)) => model.ir_version = v as i64,
            (7, Value::Bytes(b, at)) => {
                saw_graph = true;
                read_graph(b, at, &mut model)?;
            }
            (14, Value::Bytes(b, at)) => {
                let (mut key, mut value) = (String::new(), String::new());
                for f in Fields::new(b, at) {
                    let f = f?;
                    match (f.number, f.value) {
                        (1, Value::Bytes(s, a)) => key = utf8(s, a)?,
                        (2, Value::Bytes(s, a)) => value = utf8(s, a)?,
                        _ => {}
                    }
                }
                model.metadata.insert(key, value);
            }
            _ => {}
        }
    }
    if !saw_graph || model.ir_version == 0 {
        return Err(OnnxFileError {
            what: "no ONNX graph or IR version found (is this an ONNX file?)".into(),
            offset: 0,
        });
    }
    Ok(model)
}

fn read_graph(bytes: &[u8], base: usize, model: &mut ModelFile) -> Result<(), OnnxFileError> {
    for field in Fields::new(bytes, base) {
        let field = field?;
        match (field.number, field.value) {
            (11, Value::Bytes(b, at)) => model.inputs.push(read_value_info(b, at)?),
            (12, Value::Bytes(b, at)) => model.outputs.push(read_value_info(b, at)?),
            _ => {}
        }
    }
    Ok(())
}

fn read_value_info(bytes: &[u8], base: usize) -> Result<TensorSpec, OnnxFileError> {
    let mut spec = TensorSpec {
        name: String::new(),
        elem_type: 0,
        shape: Vec::new(),
    };
    for field in Fields::new(bytes, base) {
        let field = field?;
        match (field.number, field.value) {
            (1, Value::Bytes(b, at)) => spec.name = utf8(b, at)?,
            (2, Value::Bytes(type_proto, at)) => {
                for f in Fields::new(type_proto, at) {
                    if let (1, Value::Bytes(tensor, at)) = {
                        let f = f?;
                        (f.number, f.value)
                    } {
                        read_tensor_type(tensor, at, &mut spec)?;
                    }
                }
            }
            _ => {}
        }
    }
    Ok(spec)
}

fn read_tensor_type(bytes: &[u8], base: usize, spec: &mut TensorSpec) -> Result<(), OnnxFileError> {
    for field in Fields::new(bytes, base) {
        let field = field?;
        match (field.number, field.value) {
            (1, Value::Varint(v)) => spec.elem_type = v as i32,
            (2, Value::Bytes(shape, at)) => {
                for dim in Fields::new(shape, at) {
                    let dim = dim?;
                    let (1, Value::Bytes(d, at)) = (dim.number, dim.value) else {
                        continue;
                    };
                    let mut out = Dim::Unknown;
                    for f in Fields::new(d, at) {
                        let f = f?;
                        match (f.number, f.value) {
                            (1, Value::Varint(v)) => out = Dim::Fixed(v as i64),
                            (2, Value::Bytes(s, a)) => out = Dim::Symbolic(utf8(s, a)?),
                            _ => {}
                        }
                    }
                    spec.shape.push(out);
                }
            }
            _ => {}
        }
    }
    Ok(())
}

fn utf8(b: &[u8], at: usize) -> Result<String, OnnxFileError> {
    String::from_utf8(b.to_vec()).map_err(|e| OnnxFileError {
        what: "a string that is not UTF-8".into(),
        offset: at + e.utf8_error().valid_up_to(),
    })
}

enum Value<'a> {
    Varint(u64),
    /// Length-delimited payload and the file offset where it starts.
    Bytes(&'a [u8], usize),
    Fixed,
}

struct Field<'a> {
    number: u64,
    value: Value<'a>,
}

/// Iterates the fields of one protobuf message; `base` is the message's offset in the file.
struct Fields<'a> {
    bytes: &'a [u8],
    pos: usize,
    base: usize,
    failed: bool,
}

impl<'a> Fields<'a> {
    fn new(bytes: &'a [u8], base: usize) -> Self {
        Self {
            bytes,
            pos: 0,
            base,
            failed: false,
        }
    }

    fn err(&mut self, what: &str) -> Option<Result<Field<'a>, OnnxFileError>> {
        self.failed = true;
        Some(Err(OnnxFileError {
            what: what.into(),
            offset: self.base + self.pos,
        }))
    }

    fn varint(&mut self) -> Option<u64> {
        let mut v = 0u64;
        for shift in (0..64).step_by(7) {
            let b = *self.bytes.get(self.pos)?;
            self.pos += 1;
            v |= u64::from(b & 0x7f) << shift;
            if b & 0x80 == 0 {
                return Some(v);
            }
        }
        None
    }
}

impl<'a> Iterator for Fields<'a> {
    type Item = Result<Field<'a>, OnnxFileError>;

    fn next(&mut self) -> Option<Self::Item> {
        if self.failed || self.pos >= self.bytes.len() {
            return None;
        }
        let start = self.pos;
        let Some(key) = self.varint() else {
            self.pos = start;
            return self.err("a truncated field key");
        };
        let number = key >> 3;
        if number == 0 {
            self.pos = start;
            return self.err("field number 0 (not protobuf)");
        }
        let value = match key & 7 {
            0 => match self.varint() {
                Some(v) => Value::Varint(v),
                None => return self.err("a truncated varint"),
            },
            1 | 5 => {
                let len = if key & 7 == 1 { 8 } else { 4 };
                if self.pos + len > self.bytes.len() {
                    return self.err("a truncated fixed-width value");
                }
                self.pos += len;
                Value::Fixed
            }
            2 => {
                let Some(len) = self.varint() else {
                    return self.err("a truncated length");
                };
                let at = self.pos;
                let end = at
                    .checked_add(len as usize)
                    .filter(|&e| e <= self.bytes.len());
                let Some(end) = end else {
                    return self.err(&format!(
                        "a field of {len} bytes that runs past the end of the data (file truncated?)"
                    ));
                };
                self.pos = end;
                Value::Bytes(&self.bytes[at..end], self.base + at)
            }
            other => {
                self.pos = start;
                return self.err(&format!("wire type {other} (not an ONNX protobuf)"));
            }
        };
        Some(Ok(Field { number, value }))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn varint(mut v: u64, out: &mut Vec<u8>) {
        loop {
            let b = (v & 0x7f) as u8;
            v >>= 7;
            if v == 0 {
                out.push(b);
                return;
            }
            out.push(b | 0x80);
        }
    }

    fn bytes_field(n: u64, payload: &[u8], out: &mut Vec<u8>) {
        varint(n << 3 | 2, out);
        varint(payload.len() as u64, out);
        out.extend_from_slice(payload);
    }

    /// A hand-built model: ir_version 8, one input `x` [batch, 3], metadata a=b.
    fn tiny() -> Vec<u8> {
        let mut dim_b = Vec::new();
        bytes_field(2, b"batch", &mut dim_b);
        let mut dim_3 = Vec::new();
        varint(1 << 3, &mut dim_3);
        varint(3, &mut dim_3);
        let mut shape = Vec::new();
        bytes_field(1, &dim_b, &mut shape);
        bytes_field(1, &dim_3, &mut shape);
        let mut tensor = Vec::new();
        varint(1 << 3, &mut tensor);
        varint(1, &mut tensor);
        bytes_field(2, &shape, &mut tensor);
        let mut ty = Vec::new();
        bytes_field(1, &tensor, &mut ty);
        let mut vi = Vec::new();
        bytes_field(1, b"x", &mut vi);
        bytes_field(2, &ty, &mut vi);
        let mut graph = Vec::new();
        bytes_field(11, &vi, &mut graph);
        let mut kv = Vec::new();
        bytes_field(1, b"a", &mut kv);
        bytes_field(2, b"b", &mut kv);
        let mut model = Vec::new();
        varint(1 << 3, &mut model);
        varint(8, &mut model);
        bytes_field(7, &graph, &mut model);
        bytes_field(14, &kv, &mut model);
        model
    }

    #[test]
    fn reads_inputs_and_metadata() {
        let m = read_model(&tiny()).unwrap();
        assert_eq!(m.ir_version, 8);
        assert_eq!(m.metadata.get("a").map(String::as_str), Some("b"));
        assert_eq!(m.inputs.len(), 1);
        assert_eq!(m.inputs[0].name, "x");
        assert_eq!(m.inputs[0].elem_type, 1);
        assert_eq!(
            m.inputs[0].shape,
            vec![Dim::Symbolic("batch".into()), Dim::Fixed(3)]
        );
    }

    #[test]
    fn truncated_and_foreign_files_are_errors_with_offsets() {
        let full = tiny();
        let mut failed = 0;
        for cut in 1..full.len() {
            // Every prefix either fails cleanly, pointing inside what it was given, or (when the cut falls
            // between fields) parses with parts missing.
            if let Err(e) = read_model(&full[..cut]) {
                assert!(e.offset <= cut && !e.what.is_empty(), "cut {cut}: {e}");
                failed += 1;
            }
        }
        assert!(failed > 0, "some cut lands inside a field");
        let e = read_model(&full[..full.len() - 3]).unwrap_err();
        assert!(e.what.contains("past the end"), "{e}");
        assert!(e.offset > 0 && e.offset < full.len());
        assert!(read_model(b"").unwrap_err().what.contains("empty"));
        let e = read_model(b"not an onnx file at all\n").unwrap_err();
        assert!(e.to_string().contains("byte"), "{e}");
        let e = read_model(&[0x08, 0x01]).unwrap_err();
        assert!(e.what.contains("no ONNX graph"), "{e}");
    }
}
