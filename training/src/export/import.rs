//! The exporter's inverse: reads a PADENet ONNX file written by [`super::to_onnx`] back into a
//! burn [`PadeNet`].
//!
//! Why: the shipped model is committed only as ONNX (a few MB; run folders with burn checkpoints
//! are not), so this is how a later run starts from it (`panodepth-train import`, then
//! `fit --init-weights`) instead of from scratch. The configuration comes from the file's
//! `config_json` metadata; every weight is looked up by the name the exporter gave it (the
//! module path, e.g. `encoder.stages.0.convs.0.weight`) and its shape checked, and a file
//! holding weights this network does not have is refused, so nothing is silently dropped.

use std::collections::HashMap;
use std::path::Path;

use burn::config::Config;
use burn::module::Param;
use burn::nn::Linear;
use burn::nn::conv::Conv2d;
use burn::tensor::{Device, Tensor, TensorData};
use prost::Message;

use super::ExportError;
use super::proto::{ModelProto, TensorProto, tensor_proto::DataType};
use crate::model::{PadeNet, PadeNetConfig};

/// Initializers of the exported graph that are constants of the architecture, not weights.
const GRAPH_CONSTANTS: [&str; 6] =
    ["rgb_mean", "rgb_std", "unsqueeze_axes_2_3", "shape_1_1", "resize_scales_2x", "max_inverse_depth_per_m"];

/// Reads `path` and returns the network it holds with its configuration.
///
/// # Errors
/// [`ExportError::Io`] when the file cannot be read; [`ExportError::Weights`] when it is not a
/// PADENet export (no `config_json`, a missing or misshapen weight, an unknown initializer).
pub fn read_onnx(path: &Path, device: &Device) -> Result<(PadeNetConfig, PadeNet), ExportError> {
    let bytes = std::fs::read(path).map_err(|source| ExportError::Io { path: path.to_owned(), source })?;
    let bad = |what: String| ExportError::Weights(format!("{}: {what}", path.display()));
    let model = ModelProto::decode(bytes.as_slice()).map_err(|e| bad(format!("not an ONNX model ({e})")))?;
    let config_json = model
        .metadata_props
        .iter()
        .find(|p| p.key.as_deref() == Some("config_json"))
        .and_then(|p| p.value.clone())
        .ok_or_else(|| bad("no `config_json` metadata (not written by panodepth-train export)".into()))?;
    let config = PadeNetConfig::load_binary(config_json.as_bytes()).map_err(|e| bad(format!("config_json: {e}")))?;
    let graph = model.graph.ok_or_else(|| bad("no graph".into()))?;
    let mut weights = Weights { by_name: HashMap::new(), device: device.clone() };
    for t in graph.initializer {
        let name = t.name.clone().unwrap_or_default();
        weights.by_name.insert(name, t);
    }
    // A seed is needed to build the module; every parameter is then replaced.
    let net = config.init(device, 0).map_err(|e| bad(e.to_string()))?;
    let net = weights.fill(net).map_err(bad)?;
    let leftover: Vec<&str> =
        weights.by_name.keys().map(String::as_str).filter(|n| !GRAPH_CONSTANTS.contains(n)).collect();
    if !leftover.is_empty() {
        return Err(bad(format!("initializers this configuration has no place for: {leftover:?}")));
    }
    Ok((config, net))
}

/// The graph's initializers by name, consumed as they are placed.
struct Weights {
    by_name: HashMap<String, TensorProto>,
    device: Device,
}

impl Weights {
    fn fill(&mut self, mut net: PadeNet) -> Result<PadeNet, String> {
        for (s, stage) in net.encoder.stages.iter_mut().enumerate() {
            for (c, layer) in stage.convs.iter_mut().enumerate() {
                self.conv(layer, &format!("encoder.stages.{s}.convs.{c}"))?;
            }
        }
        self.linear(&mut net.scene.global_fc, "scene.global_fc")?;
        self.conv(&mut net.scene.pixel, "scene.pixel")?;
        for (i, layer) in net.scene.dilated.iter_mut().enumerate() {
            self.conv(layer, &format!("scene.dilated.{i}"))?;
        }
        self.conv(&mut net.scene.fuse, "scene.fuse")?;
        for (l, level) in net.decoder.levels.iter_mut().enumerate() {
            self.conv(&mut level.conv, &format!("decoder.levels.{l}.conv"))?;
            self.conv(&mut level.head, &format!("decoder.levels.{l}.head"))?;
        }
        let max_inv = self.take::<1>("max_inverse_depth_per_m", &[])?.into_data().try_to_vec::<f32>();
        let max_inv = max_inv.map_err(|e| format!("max_inverse_depth_per_m: {e:?}"))?;
        if max_inv.first().copied() != Some(net.max_inverse_depth_per_m) {
            return Err(format!(
                "max_inverse_depth_per_m {max_inv:?} differs from the configuration's {}",
                net.max_inverse_depth_per_m
            ));
        }
        Ok(net)
    }

    fn conv(&mut self, layer: &mut Conv2d, name: &str) -> Result<(), String> {
        self.param(&mut layer.weight, &format!("{name}.weight"))?;
        layer.bias.as_mut().map_or(Ok(()), |b| self.param(b, &format!("{name}.bias")))
    }

    fn linear(&mut self, layer: &mut Linear, name: &str) -> Result<(), String> {
        self.param(&mut layer.weight, &format!("{name}.weight"))?;
        layer.bias.as_mut().map_or(Ok(()), |b| self.param(b, &format!("{name}.bias")))
    }

    /// Replaces `param` by initializer `name`, which must have its shape.
    fn param<const D: usize>(&mut self, param: &mut Param<Tensor<D>>, name: &str) -> Result<(), String> {
        let dims = param.val().dims();
        *param = Param::from_tensor(self.take::<D>(name, &dims)?);
        Ok(())
    }

    /// Removes initializer `name` and returns it as a tensor of shape `dims` (`[]` = a scalar,
    /// returned with shape `[1]`).
    fn take<const D: usize>(&mut self, name: &str, dims: &[usize]) -> Result<Tensor<D>, String> {
        let t = self.by_name.remove(name).ok_or_else(|| format!("missing initializer `{name}`"))?;
        let file_dims: Vec<usize> = t.dims.iter().map(|&d| d as usize).collect();
        if file_dims != dims {
            return Err(format!("`{name}` has shape {file_dims:?}, the configuration needs {dims:?}"));
        }
        if t.data_type != Some(DataType::Float as i32) {
            return Err(format!("`{name}` is not float32"));
        }
        let n: usize = dims.iter().product();
        let values: Vec<f32> = match (&t.raw_data, t.float_data.as_slice()) {
            (Some(raw), _) if raw.len() == 4 * n => {
                raw.chunks_exact(4).map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]])).collect()
            }
            (None, floats) if floats.len() == n => floats.to_vec(),
            _ => return Err(format!("`{name}` holds the wrong number of values for {dims:?}")),
        };
        let shape: Vec<usize> = if dims.is_empty() { vec![1] } else { dims.to_vec() };
        Ok(Tensor::<D>::from_data(TensorData::new(values, shape), &self.device))
    }
}

#[cfg(test)]
mod tests {
    use burn::tensor::{Device, Tensor, TensorData};
    use prost::Message;

    use super::read_onnx;
    use crate::export::{ExportOptions, proto::ModelProto, to_onnx, write_onnx};
    use crate::model::PadeNetConfig;
    use crate::model::tests::pseudo_random;

    fn exported(config: &PadeNetConfig, seed: u64, dir: &std::path::Path) -> (crate::model::PadeNet, std::path::PathBuf) {
        let net = config.init(&Device::flex(), seed).unwrap();
        let path = dir.join(format!("seed{seed}.onnx"));
        write_onnx(&to_onnx(&net, config, &ExportOptions::new("custom")).unwrap(), &path).unwrap();
        (net, path)
    }

    fn finest(net: &crate::model::PadeNet) -> Vec<f32> {
        let x = Tensor::<4>::from_data(TensorData::new(pseudo_random(3 * 32 * 64, 11), [1, 3, 32, 64]), &Device::flex());
        net.forward(x).finest().to_data().try_into_vec_as::<f32>().unwrap()
    }

    /// Export → import gives the same network (bit for bit on a forward pass), not the
    /// freshly initialised one it was built from.
    #[test]
    fn an_export_reads_back_to_the_same_network() {
        let dir = tempfile::tempdir().unwrap();
        let config = PadeNetConfig::tiny();
        let (original, path) = exported(&config, 3, dir.path());
        let (read_config, read) = read_onnx(&path, &Device::flex()).unwrap();
        assert_eq!(read_config, config);
        assert_eq!(finest(&read), finest(&original));
        let fresh = config.init(&Device::flex(), 0).unwrap();
        assert_ne!(finest(&fresh), finest(&original), "seed 0 must differ from seed 3 for this test to mean anything");
    }

    /// A file that is not ONNX, lacks a weight, holds one of another shape, or one too many is
    /// refused with a message naming the problem.
    #[test]
    fn damaged_or_foreign_files_are_refused() {
        let dir = tempfile::tempdir().unwrap();
        let (_, path) = exported(&PadeNetConfig::tiny(), 3, dir.path());
        let dev = Device::flex();
        let rewrite = |edit: &dyn Fn(&mut ModelProto)| {
            let mut model = ModelProto::decode(std::fs::read(&path).unwrap().as_slice()).unwrap();
            edit(&mut model);
            let p = dir.path().join("edited.onnx");
            std::fs::write(&p, model.encode_to_vec()).unwrap();
            read_onnx(&p, &dev).err().map(|e| e.to_string()).unwrap_or_default()
        };
        let junk = dir.path().join("junk.onnx");
        std::fs::write(&junk, b"not a model at all").unwrap();
        assert!(read_onnx(&junk, &dev).unwrap_err().to_string().contains("not an ONNX model"));
        let name = "decoder.levels.3.head.weight";
        let init = |m: &mut ModelProto| m.graph.as_mut().unwrap().initializer.iter().position(|t| t.name.as_deref() == Some(name)).unwrap();
        let missing = rewrite(&|m| {
            let i = init(m);
            m.graph.as_mut().unwrap().initializer.remove(i);
        });
        assert!(missing.contains("missing initializer `decoder.levels.3.head.weight`"), "{missing}");
        let reshaped = rewrite(&|m| {
            let i = init(m);
            m.graph.as_mut().unwrap().initializer[i].dims.reverse();
        });
        assert!(reshaped.contains("has shape"), "{reshaped}");
        let extra = rewrite(&|m| {
            let i = init(m);
            let mut t = m.graph.as_ref().unwrap().initializer[i].clone();
            t.name = Some("decoder.levels.4.head.weight".into());
            m.graph.as_mut().unwrap().initializer.push(t);
        });
        assert!(extra.contains("no place for"), "{extra}");
        let no_config = rewrite(&|m| m.metadata_props.retain(|p| p.key.as_deref() != Some("config_json")));
        assert!(no_config.contains("config_json"), "{no_config}");
    }

    /// `fit --init-weights M.onnx` starts from the exported network, and refuses one of another
    /// configuration.
    #[test]
    fn a_run_can_start_from_an_export() {
        use crate::fit::{AugmentConfig, Backend, FitConfig, Regimen, initial_model, steady::SteadyRule};
        let dir = tempfile::tempdir().unwrap();
        let config = PadeNetConfig::tiny();
        let (original, path) = exported(&config, 3, dir.path());
        let cfg = FitConfig {
            data: dir.path().into(),
            val: None,
            val_fraction: 0.2,
            regimen: Regimen::Supervised,
            epochs: 1,
            batch_size: 2,
            learning_rate: 1e-4,
            width: 64,
            seed: 0,
            max_batches_per_epoch: None,
            max_val_samples: None,
            checkpoint_every: 10,
            steady: SteadyRule { window: 2, tolerance: 0.05, max_fraction: 0.5 },
            augment: AugmentConfig { roll: false, flip: false, jitter: 0.0 },
            model: config.clone(),
            backend: Backend::Flex,
            init_weights: Some(path.clone()),
        };
        let started = initial_model(&cfg, &Device::flex()).unwrap();
        assert_eq!(finest(&started), finest(&original));
        let other = FitConfig { model: PadeNetConfig { scene_channels: 9, ..config }, ..cfg };
        let err = initial_model(&other, &Device::flex()).unwrap_err().to_string();
        assert!(err.contains("another configuration"), "{err}");
    }
}
