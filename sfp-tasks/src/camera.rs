//! Camera frames of the 2-D tasks, drawn as the source environments draw them.
//!
//! [`pusht_frame`] is gym-pusht's / diffusion_policy's `PushTImageEnv` picture (`../shared/PUSHT.md`,
//! "How the source draws it"): a white 512 × 512 canvas in pixel coordinates (y down), the goal
//! T filled `LightGreen`, then pymunk's debug draw in the order the shapes were added — the four
//! walls (segments of radius 2, `LightGray`), the agent (a disc of radius 15 in `RoyalBlue` with a
//! disc of radius 11 in its light colour on top), the T's two boxes (each filled with the light
//! colour of `LightSlateGray`, then every edge as a fat segment of radius 2 in the base colour) —
//! and the canvas resized to 96 × 96 by OpenCV's default bilinear `cv2.resize`.
//!
//! What is ours, not the source's: the rasteriser (a pixel belongs to a shape when its centre
//! `(x + 0.5, y + 0.5)` does; pygame's edge rules differ by up to a pixel of the 512 canvas,
//! a sixth of a pixel after the resize) and the resize in `f32` with round-half-up (OpenCV's
//! 11-bit fixed-point weights can differ by one grey level). The picture the policy sees is the
//! same scene at the same resolution, not the source's bytes.

use crate::geom::{point_in_convex, point_segment_distance, Pose, Pt};

/// A frame as a camera delivers it: `height × width × channels` bytes, rows top to bottom,
/// channels interleaved (`[H, W, C]`, what gymnasium and LeRobot arrays hold).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Frame {
    /// Rows.
    pub height: usize,
    /// Columns.
    pub width: usize,
    /// Channels (3: RGB).
    pub channels: usize,
    /// `height · width · channels` bytes.
    pub pixels: Vec<u8>,
}

/// An RGB colour.
pub type Rgb = [u8; 3];

/// `LightGreen`: the goal T.
pub const LIGHT_GREEN: Rgb = [144, 238, 144];
/// `LightGray`: the walls.
pub const LIGHT_GRAY: Rgb = [211, 211, 211];
/// `RoyalBlue`: the agent.
pub const ROYAL_BLUE: Rgb = [65, 105, 225];
/// `LightSlateGray`: the block.
pub const LIGHT_SLATE_GRAY: Rgb = [119, 136, 153];

/// pymunk_override's light colour: `min(1.2 · c, 255)` per channel.
pub fn light(c: Rgb) -> Rgb {
    c.map(|v| (v as f64 * 1.2).min(255.0) as u8)
}

/// An RGB canvas in pixel coordinates (y down), drawn into shape by shape (painter's order).
#[derive(Clone, Debug)]
pub struct Canvas {
    size: usize,
    rgb: Vec<u8>,
}

impl Canvas {
    /// A white `size × size` canvas.
    pub fn white(size: usize) -> Self {
        Self { size, rgb: vec![255; size * size * 3] }
    }

    /// Paints every pixel whose centre lies in the box `[x0, x1) × [y0, y1)` and satisfies
    /// `inside`.
    fn paint(&mut self, bounds: [f64; 4], colour: Rgb, inside: impl Fn(Pt) -> bool) {
        let clamp = |v: f64| (v.max(0.0) as usize).min(self.size);
        let (x0, x1) = (clamp(bounds[0].floor()), clamp(bounds[2].ceil() + 1.0));
        let (y0, y1) = (clamp(bounds[1].floor()), clamp(bounds[3].ceil() + 1.0));
        for y in y0..y1 {
            for x in x0..x1 {
                if inside([x as f64 + 0.5, y as f64 + 0.5]) {
                    let at = (y * self.size + x) * 3;
                    self.rgb[at..at + 3].copy_from_slice(&colour);
                }
            }
        }
    }

    /// A filled convex polygon (either orientation).
    pub fn convex(&mut self, points: &[Pt], colour: Rgb) {
        self.paint(bounds(points, 0.0), colour, |p| point_in_convex(p, points));
    }

    /// A filled disc.
    pub fn disc(&mut self, centre: Pt, radius: f64, colour: Rgb) {
        let b = [centre[0] - radius, centre[1] - radius, centre[0] + radius, centre[1] + radius];
        self.paint(b, colour, |p| (p[0] - centre[0]).powi(2) + (p[1] - centre[1]).powi(2) <= radius * radius);
    }

    /// A segment of half-width `radius` with round caps (pymunk's fat segment).
    pub fn fat_segment(&mut self, a: Pt, b: Pt, radius: f64, colour: Rgb) {
        self.paint(bounds(&[a, b], radius), colour, |p| point_segment_distance(p, a, b) <= radius);
    }

    /// The canvas resized to `out × out` as `cv2.resize(img, (out, out))` does by default
    /// (bilinear, pixel centres aligned: source coordinate `(d + 0.5) · scale − 0.5`, clamped
    /// at the borders).
    pub fn resized(&self, out: usize) -> Frame {
        let scale = self.size as f32 / out as f32;
        let taps: Vec<(usize, usize, f32)> = (0..out)
            .map(|d| {
                let s = ((d as f32 + 0.5) * scale - 0.5).max(0.0);
                let i = (s.floor() as usize).min(self.size - 1);
                (i, (i + 1).min(self.size - 1), s - i as f32)
            })
            .collect();
        let mut pixels = vec![0u8; out * out * 3];
        for (row, &(y0, y1, fy)) in taps.iter().enumerate() {
            for (col, &(x0, x1, fx)) in taps.iter().enumerate() {
                for c in 0..3 {
                    let at = |y: usize, x: usize| self.rgb[(y * self.size + x) * 3 + c] as f32;
                    let top = at(y0, x0) * (1.0 - fx) + at(y0, x1) * fx;
                    let bottom = at(y1, x0) * (1.0 - fx) + at(y1, x1) * fx;
                    let v = top * (1.0 - fy) + bottom * fy;
                    pixels[(row * out + col) * 3 + c] = (v + 0.5).floor().clamp(0.0, 255.0) as u8;
                }
            }
        }
        Frame { height: out, width: out, channels: 3, pixels }
    }
}

fn bounds(points: &[Pt], pad: f64) -> [f64; 4] {
    let mut b = [f64::INFINITY, f64::INFINITY, f64::NEG_INFINITY, f64::NEG_INFINITY];
    for p in points {
        b = [b[0].min(p[0]), b[1].min(p[1]), b[2].max(p[0]), b[3].max(p[1])];
    }
    [b[0] - pad, b[1] - pad, b[2] + pad, b[3] + pad]
}

/// Side of the source's canvas.
pub const PUSHT_CANVAS: usize = 512;
/// Side of the frame `PushTImageEnv` returns.
pub const PUSHT_FRAME: usize = 96;
/// pusht_env's wall segments: `(5, 506)–(5, 5)`, `(5, 5)–(506, 5)`, `(506, 5)–(506, 506)`,
/// `(5, 506)–(506, 506)`, radius 2, added before the agent and the block.
const WALLS: [[Pt; 2]; 4] = [
    [[5.0, 506.0], [5.0, 5.0]],
    [[5.0, 5.0], [506.0, 5.0]],
    [[506.0, 5.0], [506.0, 506.0]],
    [[5.0, 506.0], [506.0, 506.0]],
];

/// The 512 × 512 Push-T canvas for a block pose, agent position and goal pose.
pub fn pusht_canvas(block: &Pose, agent: Pt, goal: &Pose) -> Canvas {
    let mut canvas = Canvas::white(PUSHT_CANVAS);
    let parts = crate::geom::t_parts_local();
    for part in &parts {
        let world: Vec<Pt> = part.iter().map(|&p| goal.apply(p)).collect();
        canvas.convex(&world, LIGHT_GREEN);
    }
    for [a, b] in WALLS {
        canvas.fat_segment(a, b, 2.0, LIGHT_GRAY);
    }
    canvas.disc(agent, 15.0, ROYAL_BLUE);
    canvas.disc(agent, 11.0, light(ROYAL_BLUE));
    for part in &parts {
        let world: Vec<Pt> = part.iter().map(|&p| block.apply(p)).collect();
        canvas.convex(&world, light(LIGHT_SLATE_GRAY));
        for i in 0..world.len() {
            canvas.fat_segment(world[i], world[(i + 1) % world.len()], 2.0, LIGHT_SLATE_GRAY);
        }
    }
    canvas
}

/// The 96 × 96 RGB frame of `PushTImageEnv` for a block pose and agent position.
pub fn pusht_frame(block: &Pose, agent: Pt, goal: &Pose) -> Frame {
    pusht_canvas(block, agent, goal).resized(PUSHT_FRAME)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pixel(f: &Frame, x: usize, y: usize) -> Rgb {
        let at = (y * f.width + x) * 3;
        [f.pixels[at], f.pixels[at + 1], f.pixels[at + 2]]
    }

    #[test]
    fn light_colour_saturates_per_channel() {
        assert_eq!(light(ROYAL_BLUE), [78, 126, 255]);
        assert_eq!(light(LIGHT_SLATE_GRAY), [142, 163, 183]);
    }

    #[test]
    fn resize_of_a_flat_canvas_is_flat_and_a_half_split_is_split() {
        let mut c = Canvas::white(512);
        assert!(c.resized(96).pixels.iter().all(|&v| v == 255));
        c.convex(&[[0.0, 0.0], [256.0, 0.0], [256.0, 512.0], [0.0, 512.0]], [0, 0, 0]);
        let f = c.resized(96);
        // Output column 47 samples source x = 47.5 · 16/3 − 0.5 = 252.8: black; column 48, 258.1: white.
        assert_eq!(pixel(&f, 47, 50), [0, 0, 0]);
        assert_eq!(pixel(&f, 48, 50), [255, 255, 255]);
    }

    #[test]
    fn the_scene_has_its_parts_where_the_source_puts_them() {
        let goal = Pose::new(256.0, 256.0, std::f64::consts::FRAC_PI_4);
        // Block far from the goal, agent in the lower left.
        let block = Pose::new(400.0, 100.0, 0.0);
        let f = pusht_frame(&block, [100.0, 400.0], &goal);
        let at = |x: f64, y: f64| pixel(&f, (x * 96.0 / 512.0) as usize, (y * 96.0 / 512.0) as usize);
        assert_eq!(at(30.0, 30.0), [255, 255, 255], "background");
        assert_eq!(at(100.0, 400.0), light(ROYAL_BLUE), "agent centre: the inner disc");
        assert_eq!(at(400.0, 160.0), light(LIGHT_SLATE_GRAY), "the block's stem");
        // The goal's stem at the goal pose: body point (0, 75) turned by π/4.
        let g = goal.apply([0.0, 75.0]);
        assert_eq!(at(g[0], g[1]), LIGHT_GREEN, "goal");
        // The wall at x = 5 (radius 2) lies between output columns 0 and 1 and greys them.
        let wall = pixel(&f, 0, 50);
        assert!(wall[0] < 255 && wall[0] >= LIGHT_GRAY[0], "{wall:?}");
    }
}
