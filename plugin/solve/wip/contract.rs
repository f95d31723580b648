//! The WiP ONNX contract (docs/wip-contract.md) as the runtime checks it: a model's metadata and graph
//! signature, validated before any session is created.

use super::onnx_file::{Dim, ModelFile, TensorSpec, read_model};
use crate::solve::multilateration::Multilateration;
use std::collections::BTreeMap;

/// The contract versions this runtime understands.
pub const SUPPORTED_CONTRACT_VERSIONS: &[u32] = &[2, 3];

/// The contract version from which a graph may output `sigma`, each node's uncertainty.
pub const SIGMA_SINCE_VERSION: u32 = 3;

/// Which network a model is.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Variant {
    /// WiP-H: the layout's sites in, the 24 SMPL joints (and the anchors) out.
    Human,
    /// WiP-SI: shape-invariant, the sites in, the same sites (and the anchors) out.
    ShapeInvariant,
}

/// A validated model contract.
#[derive(Clone, Debug, PartialEq)]
pub struct Contract {
    /// `wip_contract_version`.
    pub version: u32,
    /// `variant`.
    pub variant: Variant,
    /// `layout`: the sensor layout the model was trained on.
    pub layout: String,
    /// Output node names (body nodes, then the three anchors).
    pub node_names: Vec<String>,
    /// Measured node names (sites, then anchors).
    pub measured_nodes: Vec<String>,
    /// Output node of each measured node.
    pub measured_to_node: Vec<usize>,
    /// History length W.
    pub window: usize,
    /// Frame rate the model was trained at.
    pub fps: f64,
    /// WiP-H start-up seed: the mean normalised body PWD (body nodes × body nodes, row-major).
    pub seed_body_pwd: Vec<f32>,
    /// WiP-H start-up rule: the measured site whose anchor ranges each body node borrows.
    pub nearest_site: Vec<usize>,
    /// `measured_prior`: how the runtime computes the graph inputs `meas_pos` and `meas_avail`.
    pub prior: Multilateration,
    /// Whether the graph outputs `sigma` (version 3 on): each node's position uncertainty, normalised,
    /// one standard deviation per axis.
    pub has_sigma: bool,
    /// Every metadata entry, for reports (training data, licence, revision).
    pub metadata: BTreeMap<String, String>,
}

/// Why a model was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ContractError {
    /// The file could not be read at all.
    #[error("{path}: {source}")]
    File {
        /// The model file.
        path: String,
        /// The parser's error.
        source: super::onnx_file::OnnxFileError,
    },
    /// A metadata key is missing or unreadable.
    #[error("{path}: {what} (see docs/wip-contract.md)")]
    Metadata {
        /// The model file.
        path: String,
        /// What is missing or wrong.
        what: String,
    },
    /// The graph's inputs or outputs do not have the contract's names or shapes.
    #[error("{path}: graph {what} (see docs/wip-contract.md)")]
    Graph {
        /// The model file.
        path: String,
        /// What does not match.
        what: String,
    },
}

impl Contract {
    /// Number of output nodes N.
    pub fn nodes(&self) -> usize {
        self.node_names.len()
    }

    /// Number of measured nodes M.
    pub fn measured(&self) -> usize {
        self.measured_nodes.len()
    }

    /// Number of measured body sites (M − 3).
    pub fn sites(&self) -> usize {
        self.measured() - 3
    }

    /// Number of output body nodes (N − 3).
    pub fn body_nodes(&self) -> usize {
        self.nodes() - 3
    }

    /// Reads and validates a model file's contract; `path` names it in errors.
    pub fn from_bytes(bytes: &[u8], path: &str) -> Result<Self, ContractError> {
        let file = read_model(bytes).map_err(|source| ContractError::File {
            path: path.into(),
            source,
        })?;
        Self::from_model(&file, path)
    }

    /// Validates a parsed model file.
    pub fn from_model(file: &ModelFile, path: &str) -> Result<Self, ContractError> {
        let meta = &file.metadata;
        let bad = |what: String| ContractError::Metadata {
            path: path.into(),
            what,
        };
        let get = |key: &str| {
            meta.get(key).ok_or_else(|| {
                bad(format!(
                    "metadata key `{key}` is missing (has: {})",
                    if meta.is_empty() {
                        "no metadata at all; not a WiP model?".to_string()
                    } else {
                        meta.keys().cloned().collect::<Vec<_>>().join(", ")
                    }
                ))
            })
        };
        let version: u32 = get("wip_contract_version")?.trim().parse().map_err(|_| {
            bad(format!(
                "`wip_contract_version` = {:?} is not a number",
                meta["wip_contract_version"]
            ))
        })?;
        if !SUPPORTED_CONTRACT_VERSIONS.contains(&version) {
            return Err(bad(format!(
                "contract version {version} is not supported by this runtime (it understands {:?}); {}",
                SUPPORTED_CONTRACT_VERSIONS,
                if version > *SUPPORTED_CONTRACT_VERSIONS.last().unwrap_or(&0) {
                    "the model is newer than this build: update wip_mocap"
                } else {
                    "migrate it with `python -m wip_train.recover --onnx OLD.onnx --out CKPT.pt --export NEW.onnx` \
                     (training/; version 1 computed the measured prior inside the graph)"
                }
            )));
        }
        let variant = match get("variant")?.as_str() {
            "wip-h" => Variant::Human,
            "wip-si" => Variant::ShapeInvariant,
            other => {
                return Err(bad(format!(
                    "`variant` = {other:?}; expected \"wip-h\" or \"wip-si\""
                )));
            }
        };
        let json_list = |key: &str| -> Result<Vec<serde_json::Value>, ContractError> {
            serde_json::from_str(get(key)?)
                .map_err(|e| bad(format!("`{key}` is not a JSON list: {e}")))
        };
        let strings = |key: &str| -> Result<Vec<String>, ContractError> {
            json_list(key)?
                .into_iter()
                .map(|v| {
                    v.as_str()
                        .map(str::to_string)
                        .ok_or_else(|| bad(format!("`{key}` holds a non-string entry {v}")))
                })
                .collect()
        };
        let indices = |key: &str| -> Result<Vec<usize>, ContractError> {
            json_list(key)?
                .into_iter()
                .map(|v| {
                    v.as_u64()
                        .map(|u| u as usize)
                        .ok_or_else(|| bad(format!("`{key}` holds a non-index entry {v}")))
                })
                .collect()
        };
        let node_names = strings("node_names")?;
        let measured_nodes = strings("measured_nodes")?;
        let measured_to_node = indices("measured_to_node")?;
        let anchor_names = strings("anchor_names")?;
        let window: usize = get("window")?
            .trim()
            .parse()
            .ok()
            .filter(|&w| w >= 1)
            .ok_or_else(|| {
                bad(format!(
                    "`window` = {:?} is not a positive integer",
                    meta["window"]
                ))
            })?;
        let fps: f64 = get("fps")?
            .trim()
            .parse()
            .ok()
            .filter(|f: &f64| f.is_finite() && *f > 0.0)
            .ok_or_else(|| {
                bad(format!(
                    "`fps` = {:?} is not a positive number",
                    meta["fps"]
                ))
            })?;
        get("normalisation")?;
        get("startup")?;
        let layout = get("layout")?.clone();
        if anchor_names.len() != 3 {
            return Err(bad(format!(
                "`anchor_names` lists {} anchors; the contract has 3",
                anchor_names.len()
            )));
        }
        let (n, m) = (node_names.len(), measured_nodes.len());
        if n < 4 || m < 5 {
            return Err(bad(format!(
                "{n} output nodes and {m} measured nodes; the contract needs at least one body node and two sites besides the 3 anchors"
            )));
        }
        if node_names[n - 3..] != anchor_names[..] || measured_nodes[m - 3..] != anchor_names[..] {
            return Err(bad(
                "`node_names` and `measured_nodes` must end with the three `anchor_names`".into(),
            ));
        }
        if measured_to_node.len() != m || measured_to_node.iter().any(|&k| k >= n) {
            return Err(bad(format!(
                "`measured_to_node` must list {m} output nodes below {n}, got {measured_to_node:?}"
            )));
        }
        let (mut seed_body_pwd, mut nearest_site) = (Vec::new(), Vec::new());
        if variant == Variant::Human {
            let rows: Vec<Vec<f64>> = serde_json::from_str(get("seed_body_pwd")?)
                .map_err(|e| bad(format!("`seed_body_pwd` is not a JSON matrix: {e}")))?;
            let nb = n - 3;
            if rows.len() != nb || rows.iter().any(|r| r.len() != nb) {
                return Err(bad(format!("`seed_body_pwd` must be {nb}×{nb}")));
            }
            seed_body_pwd = rows.iter().flatten().map(|&v| v as f32).collect();
            if seed_body_pwd.iter().any(|v| !v.is_finite() || *v < 0.0) {
                return Err(bad(
                    "`seed_body_pwd` holds a negative or non-finite value".into()
                ));
            }
            nearest_site = indices("nearest_site")?;
            if nearest_site.len() != nb || nearest_site.iter().any(|&s| s >= m - 3) {
                return Err(bad(format!(
                    "`nearest_site` must list {nb} site indices below {}",
                    m - 3
                )));
            }
        } else if n != m {
            return Err(bad(format!(
                "a WiP-SI model outputs its measured nodes: {n} output nodes but {m} measured"
            )));
        }
        let prior = parse_prior(get("measured_prior")?)
            .map_err(|e| bad(format!("`measured_prior`: {e}")))?;
        let contract = Self {
            version,
            variant,
            layout,
            node_names,
            measured_nodes,
            measured_to_node,
            window,
            fps,
            seed_body_pwd,
            nearest_site,
            prior,
            has_sigma: false,
            metadata: meta.clone(),
        };
        contract.check_graph(file, path)?;
        let has_sigma = file.outputs.iter().any(|t| t.name == "sigma");
        if has_sigma && version < SIGMA_SINCE_VERSION {
            return Err(ContractError::Graph {
                path: path.into(),
                what: format!(
                    "has an output `sigma`, which contract version {version} does not define (from version {SIGMA_SINCE_VERSION} on)"
                ),
            });
        }
        Ok(Self {
            has_sigma,
            ..contract
        })
    }

    fn check_graph(&self, file: &ModelFile, path: &str) -> Result<(), ContractError> {
        let (w, n, m) = (
            self.window as i64,
            self.nodes() as i64,
            self.measured() as i64,
        );
        let want_in: [(&str, &[i64]); 5] = [
            ("prev_pwd", &[w, n, n]),
            ("meas_pwd", &[w, m, m]),
            ("meas_mask", &[w, m, m]),
            ("meas_pos", &[w, m, 3]),
            ("meas_avail", &[w, m]),
        ];
        let want_out: [(&str, &[i64]); 2] = [("pose", &[n, 3]), ("pwd", &[n, n])];
        let graph_err = |what: String| ContractError::Graph {
            path: path.into(),
            what,
        };
        let find =
            |list: &[TensorSpec], name: &str, kind: &str| -> Result<TensorSpec, ContractError> {
                list.iter()
                    .find(|t| t.name == name)
                    .cloned()
                    .ok_or_else(|| {
                        graph_err(format!(
                            "has no {kind} `{name}` (has: {})",
                            list.iter()
                                .map(|t| t.name.as_str())
                                .collect::<Vec<_>>()
                                .join(", ")
                        ))
                    })
            };
        // Inputs must have the contract's fixed sizes; outputs may leave sizes symbolic (exporters often
        // cannot infer them), in which case the runtime checks the sizes it gets on every run.
        let check = |t: &TensorSpec, tail: &[i64], strict: bool| -> Result<(), ContractError> {
            if t.elem_type != 1 {
                return Err(graph_err(format!(
                    "`{}` has ONNX element type {}, the contract uses float32 (1)",
                    t.name, t.elem_type
                )));
            }
            let shape_ok = t.shape.len() == tail.len() + 1
                && t.shape[1..].iter().zip(tail).all(|(d, want)| match d {
                    Dim::Fixed(v) => v == want,
                    _ => !strict,
                });
            if !shape_ok {
                return Err(graph_err(format!(
                    "`{}` has shape {:?}; with window {} and {} / {} nodes the contract expects [batch, {}]",
                    t.name,
                    t.shape,
                    self.window,
                    self.nodes(),
                    self.measured(),
                    tail.iter()
                        .map(|v| v.to_string())
                        .collect::<Vec<_>>()
                        .join(", ")
                )));
            }
            Ok(())
        };
        for (name, tail) in want_in {
            check(&find(&file.inputs, name, "input")?, tail, true)?;
        }
        for (name, tail) in want_out {
            check(&find(&file.outputs, name, "output")?, tail, false)?;
        }
        if let Some(sigma) = file.outputs.iter().find(|t| t.name == "sigma") {
            check(sigma, &[n], false)?;
        }
        Ok(())
    }
}

/// Reads the `measured_prior` JSON object: every setting of [`Multilateration`] by its key.
fn parse_prior(text: &str) -> Result<Multilateration, String> {
    let v: serde_json::Value = serde_json::from_str(text).map_err(|e| format!("not JSON: {e}"))?;
    let number = |key: &str| -> Result<f64, String> {
        v.get(key)
            .and_then(serde_json::Value::as_f64)
            .ok_or_else(|| format!("`{key}` is missing or not a number in {text}"))
    };
    let steps = v
        .get("refine_steps")
        .and_then(serde_json::Value::as_u64)
        .ok_or_else(|| format!("`refine_steps` is missing or not a whole number in {text}"))?;
    let partial_sites = v
        .get("partial_sites")
        .and_then(serde_json::Value::as_bool)
        .ok_or_else(|| format!("`partial_sites` is missing or not true/false in {text}"))?;
    let prior = Multilateration {
        steps: usize::try_from(steps).map_err(|e| e.to_string())?,
        site_weight: number("site_weight")?,
        damping: number("damping")?,
        levenberg: number("levenberg")?,
        min_height: number("min_height")?,
        root_weight: number("root_weight")?,
        partial_sites,
    };
    prior.validate()?;
    Ok(prior)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn fixture() -> Vec<u8> {
        std::fs::read(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/tests/fixtures/wip/tiny_h.onnx"
        ))
        .expect("the committed test model")
    }

    #[test]
    fn the_fixture_model_passes() {
        let c = Contract::from_bytes(&fixture(), "tiny_h.onnx").unwrap();
        assert_eq!(c.variant, Variant::Human);
        assert_eq!((c.nodes(), c.measured(), c.window), (27, 9, 4));
        assert_eq!(c.seed_body_pwd.len(), 24 * 24);
        assert_eq!(c.layout, "feet");
        assert_eq!(c.prior.site_weight, 0.5);
        assert!(c.version >= SIGMA_SINCE_VERSION && c.has_sigma);
    }

    #[test]
    fn sigma_is_checked_and_version_2_files_without_it_still_load() {
        let file = read_model(&fixture()).unwrap();
        let mut f = file.clone();
        f.outputs.retain(|t| t.name != "sigma");
        f.metadata.insert("wip_contract_version".into(), "2".into());
        let c = Contract::from_model(&f, "m.onnx").unwrap();
        assert!(!c.has_sigma);
        let mut f = file.clone();
        f.metadata.insert("wip_contract_version".into(), "2".into());
        let e = Contract::from_model(&f, "m.onnx").unwrap_err().to_string();
        assert!(e.contains("`sigma`") && e.contains("version 2"), "{e}");
        let mut f = file;
        let sigma = f.outputs.iter_mut().find(|t| t.name == "sigma").unwrap();
        sigma.shape.push(Dim::Fixed(3));
        let e = Contract::from_model(&f, "m.onnx").unwrap_err().to_string();
        assert!(e.contains("`sigma` has shape"), "{e}");
    }

    #[test]
    fn missing_future_and_malformed_metadata_are_named() {
        let file = read_model(&fixture()).unwrap();
        let mut f = file.clone();
        f.metadata.remove("window");
        let e = Contract::from_model(&f, "m.onnx").unwrap_err().to_string();
        assert!(
            e.contains("`window` is missing") && e.contains("m.onnx"),
            "{e}"
        );
        let mut f = file.clone();
        f.metadata.insert("wip_contract_version".into(), "7".into());
        let e = Contract::from_model(&f, "m.onnx").unwrap_err().to_string();
        assert!(e.contains("version 7") && e.contains("newer"), "{e}");
        let mut f = file.clone();
        f.metadata.insert("nearest_site".into(), "[1, 2".into());
        let e = Contract::from_model(&f, "m.onnx").unwrap_err().to_string();
        assert!(e.contains("nearest_site"), "{e}");
        let mut f = file.clone();
        f.metadata.clear();
        let e = Contract::from_model(&f, "m.onnx").unwrap_err().to_string();
        assert!(e.contains("no metadata at all"), "{e}");
        let mut f = file.clone();
        f.metadata.insert("wip_contract_version".into(), "1".into());
        let e = Contract::from_model(&f, "m.onnx").unwrap_err().to_string();
        assert!(
            e.contains("version 1") && e.contains("wip_train.recover"),
            "{e}"
        );
        let mut f = file.clone();
        let prior = f.metadata["measured_prior"].replace("\"damping\"", "\"dampening\"");
        f.metadata.insert("measured_prior".into(), prior);
        let e = Contract::from_model(&f, "m.onnx").unwrap_err().to_string();
        assert!(
            e.contains("measured_prior") && e.contains("`damping` is missing"),
            "{e}"
        );
    }

    #[test]
    fn wrong_graph_shapes_are_named() {
        let file = read_model(&fixture()).unwrap();
        let mut f = file.clone();
        f.metadata.insert("window".into(), "5".into());
        let e = Contract::from_model(&f, "m.onnx").unwrap_err().to_string();
        assert!(e.contains("prev_pwd") && e.contains("window 5"), "{e}");
        let mut f = file.clone();
        f.inputs.retain(|t| t.name != "meas_mask");
        let e = Contract::from_model(&f, "m.onnx").unwrap_err().to_string();
        assert!(e.contains("no input `meas_mask`"), "{e}");
        let mut f = file;
        f.inputs.retain(|t| t.name != "meas_pos");
        let e = Contract::from_model(&f, "m.onnx").unwrap_err().to_string();
        assert!(e.contains("no input `meas_pos`"), "{e}");
    }
}
