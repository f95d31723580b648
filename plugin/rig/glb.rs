//! A small GLB writer on the `gltf` crate's JSON types: one binary buffer, tightly packed accessors.

use gltf::json;
use json::validation::{Checked, USize64};

/// Builds a glTF document and its binary chunk.
pub struct GlbBuilder {
    /// The JSON document being built.
    pub root: json::Root,
    /// Top-level extensions the typed document has no field for (`VRMC_vrm`, …), by name; written into
    /// `extensions` and listed in `extensionsUsed`.
    pub extensions: serde_json::Map<String, serde_json::Value>,
    bin: Vec<u8>,
}

impl Default for GlbBuilder {
    fn default() -> Self {
        Self::new()
    }
}

impl GlbBuilder {
    /// An empty document (asset version 2.0, generator `wip_mocap`) with one buffer.
    pub fn new() -> Self {
        let root = json::Root {
            asset: json::Asset {
                generator: Some(format!("wip_mocap {}", env!("CARGO_PKG_VERSION"))),
                ..Default::default()
            },
            ..Default::default()
        };
        Self {
            root,
            extensions: serde_json::Map::new(),
            bin: Vec::new(),
        }
    }

    /// Continues an existing document whose buffer 0 is `bin` (new data is appended after it).
    pub fn from_parts(root: json::Root, bin: Vec<u8>) -> Self {
        Self {
            root,
            extensions: serde_json::Map::new(),
            bin,
        }
    }

    fn view(
        &mut self,
        bytes: &[u8],
        target: Option<json::buffer::Target>,
    ) -> json::Index<json::buffer::View> {
        while !self.bin.len().is_multiple_of(4) {
            self.bin.push(0);
        }
        let offset = self.bin.len();
        self.bin.extend_from_slice(bytes);
        self.root.push(json::buffer::View {
            buffer: json::Index::new(0),
            byte_length: USize64(bytes.len() as u64),
            byte_offset: Some(USize64(offset as u64)),
            byte_stride: None,
            name: None,
            target: target.map(Checked::Valid),
            extensions: None,
            extras: Default::default(),
        })
    }

    /// Float data as an accessor of `kind` (`Scalar`, `Vec3`, `Vec4`, `Mat4`), with min/max when asked
    /// (positions and animation times need them).
    pub fn floats(
        &mut self,
        data: &[f32],
        kind: json::accessor::Type,
        bounds: bool,
        target: Option<json::buffer::Target>,
    ) -> json::Index<json::Accessor> {
        let width = kind.multiplicity();
        let bytes: Vec<u8> = data.iter().flat_map(|v| v.to_le_bytes()).collect();
        let view = self.view(&bytes, target);
        let (min, max) = if bounds && !data.is_empty() {
            let mut lo = vec![f32::INFINITY; width];
            let mut hi = vec![f32::NEG_INFINITY; width];
            for c in data.chunks(width) {
                for k in 0..width {
                    lo[k] = lo[k].min(c[k]);
                    hi[k] = hi[k].max(c[k]);
                }
            }
            (Some(json::Value::from(lo)), Some(json::Value::from(hi)))
        } else {
            (None, None)
        };
        self.root.push(json::Accessor {
            buffer_view: Some(view),
            byte_offset: None,
            count: USize64((data.len() / width) as u64),
            component_type: Checked::Valid(json::accessor::GenericComponentType(
                json::accessor::ComponentType::F32,
            )),
            extensions: None,
            extras: Default::default(),
            type_: Checked::Valid(kind),
            min,
            max,
            name: None,
            normalized: false,
            sparse: None,
        })
    }

    /// Unsigned 16-bit data (indices, joint indices) as an accessor of `kind`.
    pub fn u16s(
        &mut self,
        data: &[u16],
        kind: json::accessor::Type,
        target: Option<json::buffer::Target>,
    ) -> json::Index<json::Accessor> {
        let width = kind.multiplicity();
        let bytes: Vec<u8> = data.iter().flat_map(|v| v.to_le_bytes()).collect();
        let view = self.view(&bytes, target);
        self.root.push(json::Accessor {
            buffer_view: Some(view),
            byte_offset: None,
            count: USize64((data.len() / width) as u64),
            component_type: Checked::Valid(json::accessor::GenericComponentType(
                json::accessor::ComponentType::U16,
            )),
            extensions: None,
            extras: Default::default(),
            type_: Checked::Valid(kind),
            min: None,
            max: None,
            name: None,
            normalized: false,
            sparse: None,
        })
    }

    /// The finished `.glb` bytes.
    pub fn finish(mut self) -> Result<Vec<u8>, String> {
        while !self.bin.len().is_multiple_of(4) {
            self.bin.push(0);
        }
        self.root.buffers = vec![json::Buffer {
            byte_length: USize64(self.bin.len() as u64),
            name: None,
            uri: None,
            extensions: None,
            extras: Default::default(),
        }];
        let mut text = json::serialize::to_vec(&self.root).map_err(|e| e.to_string())?;
        if !self.extensions.is_empty() {
            let mut doc: serde_json::Value =
                serde_json::from_slice(&text).map_err(|e| e.to_string())?;
            let obj = doc
                .as_object_mut()
                .ok_or("the glTF root is not an object")?;
            let used = obj
                .entry("extensionsUsed")
                .or_insert_with(|| serde_json::Value::Array(Vec::new()));
            if let Some(list) = used.as_array_mut() {
                for name in self.extensions.keys() {
                    list.push(name.clone().into());
                }
            }
            let ext = obj
                .entry("extensions")
                .or_insert_with(|| serde_json::Value::Object(Default::default()));
            if let Some(map) = ext.as_object_mut() {
                map.extend(std::mem::take(&mut self.extensions));
            }
            text = serde_json::to_vec(&doc).map_err(|e| e.to_string())?;
        }
        while !text.len().is_multiple_of(4) {
            text.push(b' ');
        }
        let glb = gltf::binary::Glb {
            header: gltf::binary::Header {
                magic: *b"glTF",
                version: 2,
                length: (12 + 8 + text.len() + 8 + self.bin.len()) as u32,
            },
            json: std::borrow::Cow::Owned(text),
            bin: Some(std::borrow::Cow::Owned(self.bin)),
        };
        glb.to_vec().map_err(|e| e.to_string())
    }
}
