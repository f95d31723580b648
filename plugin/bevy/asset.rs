//! The WiP model as a Bevy asset: `asset_server.load("models/wip_h_feet.onnx")`.

use crate::solve::wip::{WipError, WipModel};
use bevy::asset::{AssetLoader, LoadContext, io::Reader};
use bevy::prelude::*;
use bevy::reflect::TypePath;

/// A WiP model whose contract was validated when it loaded.
#[derive(Asset, TypePath, Clone, Debug)]
pub struct WipModelAsset(pub WipModel);

/// Loads `.onnx` files as [`WipModelAsset`]s; a file that breaks the contract fails to load, with the
/// contract's message (which key or input is wrong).
#[derive(Default, TypePath)]
pub struct WipModelLoader;

/// Why a model asset failed to load.
#[derive(Debug, thiserror::Error)]
pub enum WipModelLoadError {
    /// The asset could not be read.
    #[error("could not read the model: {0}")]
    Io(#[from] std::io::Error),
    /// The model breaks the contract.
    #[error(transparent)]
    Contract(#[from] WipError),
}

impl AssetLoader for WipModelLoader {
    type Asset = WipModelAsset;
    type Settings = ();
    type Error = WipModelLoadError;

    async fn load(
        &self,
        reader: &mut dyn Reader,
        _settings: &(),
        load_context: &mut LoadContext<'_>,
    ) -> Result<Self::Asset, Self::Error> {
        let mut bytes = Vec::new();
        reader.read_to_end(&mut bytes).await?;
        let name = load_context.path().to_string();
        Ok(WipModelAsset(WipModel::from_bytes(bytes, &name)?))
    }

    fn extensions(&self) -> &[&str] {
        &["onnx"]
    }
}
