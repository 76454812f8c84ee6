//! A small builder of ONNX graphs: named initializers, nodes with attributes, and value infos
//! with symbolic dimensions. It knows nothing about PADENet (see `padenet.rs`).

use super::proto::{
    AttributeProto, NodeProto, TensorProto, TensorShapeProto, TypeProto, ValueInfoProto,
    attribute_proto::AttributeType, tensor_proto::DataType, tensor_shape_proto, type_proto,
};

/// One dimension of a graph input/output: a fixed size, a symbolic name, or unknown.
#[derive(Debug, Clone)]
pub enum Dim {
    /// A fixed size.
    Value(i64),
    /// A named symbolic size (e.g. `batch`): ONNX Runtime accepts any size there.
    Param(&'static str),
    /// Not stated.
    Unknown,
}

/// An attribute value.
pub enum Attr {
    Int(i64),
    Ints(Vec<i64>),
    Float(f32),
    Str(&'static str),
}

/// Accumulates the nodes and initializers of one graph.
#[derive(Default)]
pub struct GraphBuilder {
    pub nodes: Vec<NodeProto>,
    pub initializers: Vec<TensorProto>,
    next_id: usize,
}

impl GraphBuilder {
    /// A name not used before, built from `hint`.
    pub fn fresh(&mut self, hint: &str) -> String {
        self.next_id += 1;
        format!("{hint}_{}", self.next_id)
    }

    /// Adds a float32 constant, stored little-endian in `raw_data`. Returns its name.
    pub fn init_f32(&mut self, name: &str, dims: &[usize], data: &[f32]) -> String {
        debug_assert_eq!(dims.iter().product::<usize>(), data.len());
        let raw = data.iter().flat_map(|v| v.to_le_bytes()).collect();
        self.push_init(name, dims, DataType::Float, raw)
    }

    /// Adds an int64 constant. Returns its name.
    pub fn init_i64(&mut self, name: &str, dims: &[usize], data: &[i64]) -> String {
        debug_assert_eq!(dims.iter().product::<usize>(), data.len());
        let raw = data.iter().flat_map(|v| v.to_le_bytes()).collect();
        self.push_init(name, dims, DataType::Int64, raw)
    }

    fn push_init(&mut self, name: &str, dims: &[usize], dtype: DataType, raw: Vec<u8>) -> String {
        self.initializers.push(TensorProto {
            name: Some(name.to_string()),
            dims: dims.iter().map(|&d| d as i64).collect(),
            data_type: Some(dtype as i32),
            raw_data: Some(raw),
            ..Default::default()
        });
        name.to_string()
    }

    /// Adds a node with one output, named `output` or a fresh name. Returns the output name.
    /// An empty input name means "optional input left out".
    pub fn node(
        &mut self,
        op_type: &str,
        inputs: &[&str],
        output: Option<&str>,
        attrs: Vec<(&'static str, Attr)>,
    ) -> String {
        let output = match output {
            Some(name) => name.to_string(),
            None => self.fresh(&op_type.to_lowercase()),
        };
        let name = format!("{op_type}:{output}");
        self.nodes.push(NodeProto {
            input: inputs.iter().map(|s| s.to_string()).collect(),
            output: vec![output.clone()],
            name: Some(name),
            op_type: Some(op_type.to_string()),
            attribute: attrs.into_iter().map(|(n, a)| attribute(n, a)).collect(),
            ..Default::default()
        });
        output
    }
}

fn attribute(name: &str, value: Attr) -> AttributeProto {
    let mut a = AttributeProto {
        name: Some(name.to_string()),
        ..Default::default()
    };
    match value {
        Attr::Int(i) => {
            a.r#type = Some(AttributeType::Int as i32);
            a.i = Some(i);
        }
        Attr::Ints(v) => {
            a.r#type = Some(AttributeType::Ints as i32);
            a.ints = v;
        }
        Attr::Float(f) => {
            a.r#type = Some(AttributeType::Float as i32);
            a.f = Some(f);
        }
        Attr::Str(s) => {
            a.r#type = Some(AttributeType::String as i32);
            a.s = Some(s.as_bytes().to_vec());
        }
    }
    a
}

/// A float32 tensor value info with the given dimensions.
pub fn float_value_info(name: &str, dims: &[Dim]) -> ValueInfoProto {
    let dim = dims
        .iter()
        .map(|d| tensor_shape_proto::Dimension {
            value: match d {
                Dim::Value(v) => Some(tensor_shape_proto::dimension::Value::DimValue(*v)),
                Dim::Param(p) => Some(tensor_shape_proto::dimension::Value::DimParam(p.to_string())),
                Dim::Unknown => None,
            },
            ..Default::default()
        })
        .collect();
    ValueInfoProto {
        name: Some(name.to_string()),
        r#type: Some(TypeProto {
            value: Some(type_proto::Value::TensorType(type_proto::Tensor {
                elem_type: Some(DataType::Float as i32),
                shape: Some(TensorShapeProto { dim }),
            })),
            ..Default::default()
        }),
        ..Default::default()
    }
}
