//! The device loop on the host: the firmware's exact request handling (`sfp_link::Server`),
//! without an emulator, for fast checks.

use std::collections::VecDeque;
use std::time::Instant;

use anyhow::{bail, Result};
use sfp_link::{Handler, Server, Unmeasured};

use crate::transport::Transport;

/// A transport whose far end is an in-process [`Server`]: every byte sent is handed to the
/// server at once, and its replies queue up to be received.
pub struct InProcess<'m, 'w> {
    server: Server<'m, 'w, Unmeasured>,
    replies: VecDeque<u8>,
}

impl<'m, 'w> InProcess<'m, 'w> {
    /// Serves `loaded` (or reports its fault) with `arena` as working memory: the policy's,
    /// then the frame buffer ([`sfp_link::Handler::new`]).
    pub fn new(
        loaded: std::result::Result<&'m sfp_link::LoadedModel<'m>, sfp_link::ModelFault>,
        arena: &'w mut [f32],
    ) -> Self {
        Self { server: Server::new(Handler::new(loaded, arena, Unmeasured)), replies: VecDeque::new() }
    }
}

impl Transport for InProcess<'_, '_> {
    fn send(&mut self, bytes: &[u8]) -> Result<()> {
        for &b in bytes {
            let replies = &mut self.replies;
            self.server.on_byte(b, |r| replies.push_back(r));
        }
        Ok(())
    }

    fn recv(&mut self, _deadline: Instant) -> Result<u8> {
        match self.replies.pop_front() {
            Some(b) => Ok(b),
            // The server answers synchronously: an empty queue means it never will.
            None => bail!("the in-process device sent no reply"),
        }
    }
}
