//! The model's metadata contract, as written by `panodepth-train export` (see
//! `training/EXPORT.md`): the service refuses a model that does not state what it consumes and
//! produces, rather than feeding it the wrong tensor and returning plausible garbage.

use std::collections::HashMap;

use super::Error;

/// The contract version this service understands.
pub const CONTRACT_VERSION: &str = "1";
/// The only output unit the fusion understands.
pub const OUTPUT_UNIT: &str = "inverse_depth_per_m";

/// What the model promises about its input and output.
#[derive(Clone, Debug, PartialEq)]
pub struct ModelContract {
    pub model_name: String,
    pub model_version: String,
    pub input_name: String,
    pub output_name: String,
    /// Resolution the network was trained at; inputs are resized to it.
    pub native_width: usize,
    pub native_height: usize,
    /// Baseline of the training rig (m): the network's scale is only metric on that rig.
    pub training_baseline_m: f32,
    pub max_inverse_depth_per_m: f32,
}

impl ModelContract {
    /// Parses the contract from `metadata_props` and checks it against what this service supports.
    ///
    /// # Errors
    /// A missing key, an unknown contract version, an unexpected layout/unit, or a native size that
    /// is not 2:1 with multiples of 16, each named.
    pub fn from_metadata(props: &HashMap<String, String>) -> Result<Self, Error> {
        let get = |key: &str| -> Result<&str, Error> {
            props.get(key).map(String::as_str).ok_or_else(|| {
                Error::Contract(format!("model metadata lacks `{key}`: not a panodepth model (export it with `panodepth-train export`)"))
            })
        };
        let version = get("panodepth.contract_version")?;
        if version != CONTRACT_VERSION {
            return Err(Error::Contract(format!(
                "model contract version {version} is not supported (this service reads version {CONTRACT_VERSION})"
            )));
        }
        for (key, want) in [("input_layout", "NCHW"), ("input_dtype", "float32"), ("input_channels", "RGB"), ("output_unit", OUTPUT_UNIT)] {
            let got = get(key)?;
            if got != want {
                return Err(Error::Contract(format!("model metadata `{key}` is `{got}`, this service needs `{want}`")));
            }
        }
        let number = |key: &str| -> Result<f64, Error> {
            get(key)?.trim().parse::<f64>().map_err(|source| Error::ContractNumber { key: key.to_owned(), source })
        };
        let native_width = number("native_width")? as usize;
        let native_height = number("native_height")? as usize;
        if native_height == 0 || native_width != 2 * native_height || native_height % 16 != 0 {
            return Err(Error::Contract(format!("model native size {native_width}×{native_height} must be 2:1 with multiples of 16")));
        }
        Ok(Self {
            model_name: get("model_name")?.to_owned(),
            model_version: get("model_version")?.to_owned(),
            input_name: get("input_name")?.to_owned(),
            output_name: get("output_name")?.to_owned(),
            native_width,
            native_height,
            training_baseline_m: number("training_baseline_m")? as f32,
            max_inverse_depth_per_m: number("max_inverse_depth_per_m")? as f32,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn good() -> HashMap<String, String> {
        [
            ("panodepth.contract_version", "1"),
            ("model_name", "padenet-lite"),
            ("model_version", "0.1.0"),
            ("input_name", "rgb"),
            ("input_layout", "NCHW"),
            ("input_dtype", "float32"),
            ("input_channels", "RGB"),
            ("output_name", "inverse_depth"),
            ("output_unit", "inverse_depth_per_m"),
            ("native_width", "512"),
            ("native_height", "256"),
            ("training_baseline_m", "0.26"),
            ("max_inverse_depth_per_m", "10"),
        ]
        .into_iter()
        .map(|(k, v)| (k.to_owned(), v.to_owned()))
        .collect()
    }

    #[test]
    fn reads_a_complete_contract() {
        let c = ModelContract::from_metadata(&good()).unwrap();
        assert_eq!((c.native_width, c.native_height), (512, 256));
        assert_eq!(c.output_name, "inverse_depth");
        assert!((c.training_baseline_m - 0.26).abs() < 1e-6);
    }

    #[test]
    fn names_what_is_wrong() {
        let mut m = good();
        m.remove("output_unit");
        assert!(ModelContract::from_metadata(&m).unwrap_err().to_string().contains("output_unit"));
        let mut m = good();
        m.insert("output_unit".into(), "metres".into());
        assert!(ModelContract::from_metadata(&m).unwrap_err().to_string().contains("inverse_depth_per_m"));
        let mut m = good();
        m.insert("native_width".into(), "500".into());
        assert!(ModelContract::from_metadata(&m).unwrap_err().to_string().contains("2:1"));
        let mut m = good();
        m.insert("panodepth.contract_version".into(), "7".into());
        assert!(ModelContract::from_metadata(&m).unwrap_err().to_string().contains("version 7"));
    }
}
