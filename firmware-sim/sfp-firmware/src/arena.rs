//! The policy's working memory: a static buffer handed out once.

use core::cell::UnsafeCell;
use core::sync::atomic::{AtomicBool, Ordering};

/// `WORDS` f32 words of working memory in a `static`, for boards to declare under the name the
/// host looks for:
///
/// ```ignore
/// #[no_mangle]
/// static SFP_ARENA: Arena<ARENA_WORDS> = Arena::new();
/// ```
///
/// `repr(C)`, the words first: the symbol's size is `4·WORDS + 4`, from which the host's
/// build check (`sfp-harness check-build`) reads `WORDS` back.
#[repr(C)]
pub struct Arena<const WORDS: usize> {
    words: UnsafeCell<[f32; WORDS]>,
    taken: AtomicBool,
}

// SAFETY: the buffer is only reachable through `take`, which hands out at most one reference
// over the program's life, so no two contexts can alias it.
unsafe impl<const WORDS: usize> Sync for Arena<WORDS> {}

impl<const WORDS: usize> Arena<WORDS> {
    /// A zeroed arena (lives in `.bss`).
    pub const fn new() -> Self {
        Self { words: UnsafeCell::new([0.0; WORDS]), taken: AtomicBool::new(false) }
    }

    /// The whole buffer, the first time; `None` ever after.
    pub fn take(&'static self) -> Option<&'static mut [f32]> {
        if self.taken.swap(true, Ordering::AcqRel) {
            return None;
        }
        // SAFETY: the flag above makes this the only reference ever created to the buffer.
        Some(unsafe { &mut *self.words.get() })
    }
}

// The layout the host relies on.
const _: () = assert!(core::mem::size_of::<Arena<10>>() == 4 * 10 + 4);

impl<const WORDS: usize> Default for Arena<WORDS> {
    fn default() -> Self {
        Self::new()
    }
}
