//! A loaded policy: configuration, normaliser and network, all borrowing the blob.

use crate::blob::Blob;
use crate::network::Network;
use crate::normalizer::Normalizer;
use crate::sampler::ArenaPlan;
use crate::tensor::TensorSource;
use crate::{Error, ModelConfig};

/// A policy ready to run: nothing here owns memory beyond a few slice headers.
#[derive(Clone, Debug)]
pub struct Model<'a> {
    config: ModelConfig,
    normalizer: Normalizer<'a>,
    network: Network<'a>,
}

impl<'a> Model<'a> {
    /// Builds the model from any tensor source (normaliser first, then the network in
    /// architecture order). The caller checks that the source has nothing left over.
    pub fn build(config: &ModelConfig, source: &mut impl TensorSource<'a>) -> Result<Self, Error> {
        config.validate()?;
        let normalizer = Normalizer::build(config, source)?;
        let network = Network::build(config, source)?;
        Ok(Self { config: *config, normalizer, network })
    }

    /// Parses and checks a blob (see [`Blob::parse`]) and borrows its weights.
    ///
    /// ```
    /// # fn demo(flash: &[u8]) -> Result<(), sfp_core::Error> {
    /// let model = sfp_core::Model::from_blob(flash)?;
    /// let words = model.arena_len(); // size the caller's working memory from this
    /// # let _ = words; Ok(()) }
    /// ```
    pub fn from_blob(bytes: &'a [u8]) -> Result<Self, Error> {
        let blob = Blob::parse(bytes)?;
        let mut tensors = blob.tensors();
        let model = Self::build(blob.config(), &mut tensors)?;
        tensors.finish()?;
        let needed = model.arena_len() as u32;
        let stated = blob.header().arena_words;
        if stated != needed {
            return Err(Error::ArenaMismatch { stated, needed });
        }
        Ok(model)
    }

    /// The configuration.
    pub fn config(&self) -> &ModelConfig {
        &self.config
    }

    /// The normaliser.
    pub fn normalizer(&self) -> &Normalizer<'a> {
        &self.normalizer
    }

    /// The velocity network.
    pub fn network(&self) -> &Network<'a> {
        &self.network
    }

    /// f32 words of working memory a [`crate::Policy`] needs (window, history and scratch).
    pub fn arena_len(&self) -> usize {
        ArenaPlan::new(&self.config).total()
    }
}
