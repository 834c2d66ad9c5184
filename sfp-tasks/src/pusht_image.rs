//! `pusht-image`: [`PushT`] seen through its camera, as diffusion_policy's image Push-T
//! (`PushTImageEnv`, `image_pusht_diffusion_policy_cnn.yaml`) sees it.
//!
//! Same physics, start, reward, success and horizon as `pusht`; the observation is the agent's
//! position `(x, y)` (`agent_pos`, 2 numbers) and a 96 × 96 RGB [`Frame`] drawn as the source
//! draws it ([`crate::camera::pusht_frame`]). The block's pose is only in the picture.

use crate::camera::{pusht_frame, Frame, PUSHT_FRAME};
use crate::episode::{EpisodeState, Outcome, TaskModel};
use crate::geom::Pt;
use crate::pusht::{PushT, PushTExpert, GOAL};
use crate::{Expert, Snapshot};

/// The `pusht-image` task (see the module docs).
#[derive(Clone, Default)]
pub struct PushTImage {
    /// The state task underneath.
    pub inner: PushT,
}

impl PushTImage {
    /// A task; call [`crate::Task::reset`] before stepping.
    pub fn new() -> Self {
        Self { inner: PushT::new() }
    }
}

impl TaskModel for PushTImage {
    const NAME: &'static str = "pusht-image";
    const OBS_DIM: usize = 2;
    const MAX_STEPS: usize = PushT::MAX_STEPS;
    const ACTION_RANGE: [f32; 2] = <PushT as TaskModel>::ACTION_RANGE;
    const CAMERA: Option<[usize; 3]> = Some([PUSHT_FRAME, PUSHT_FRAME, 3]);

    fn episode(&self) -> &EpisodeState {
        self.inner.episode()
    }
    fn episode_mut(&mut self) -> &mut EpisodeState {
        self.inner.episode_mut()
    }
    fn start(&mut self, seed: u64) {
        self.inner.start(seed);
    }
    fn advance(&mut self, target: Pt) -> Outcome {
        self.inner.advance(target)
    }
    fn observe(&self) -> Vec<f32> {
        let agent = self.inner.agent();
        vec![agent[0] as f32, agent[1] as f32]
    }
    fn draw(&self) -> Snapshot {
        self.inner.draw()
    }
    fn render(&self) -> Option<Frame> {
        Some(pusht_frame(&self.inner.block_pose(), self.inner.agent(), &GOAL))
    }
}

/// The Push-T expert, which sees the full state (privileged), not the picture.
#[derive(Clone, Debug, Default)]
pub struct PushTImageExpert(pub PushTExpert);

impl PushTImageExpert {
    /// An expert.
    pub fn new() -> Self {
        Self(PushTExpert::new())
    }
}

impl Expert<PushTImage> for PushTImageExpert {
    fn reset(&mut self, task: &PushTImage, seed: u64) {
        self.0.reset(&task.inner, seed);
    }
    fn act(&mut self, task: &PushTImage) -> Vec<f32> {
        self.0.act(&task.inner)
    }
}
