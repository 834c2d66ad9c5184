//! PNG pictures (plotters' bitmap backend; no fonts are compiled in, so pictures carry no
//! text — the README says what each mark means).
//!
//! - [`window_picture`]: one host rollout; the agent's trajectory, and at chosen control steps
//!   the policy's whole action window (unnormalised target positions, which are positions in
//!   the workspace: every task's action is an absolute target) as a polyline from the agent,
//!   each point coloured by its window position (dark purple = position 0, the action
//!   executed now, to yellow = position W−1, the newest and noisiest) and drawn larger the
//!   later it is. As in the SFP paper's Fig. 3, later positions are less denoised, so they
//!   spread out.
//! - [`strip_picture`]: 4–6 task snapshots evenly spaced over one episode, side by side, each
//!   with the agent's trail so far.

use std::path::Path;

use anyhow::{anyhow, bail, Context, Result};
use plotters::coord::types::RangedCoordf32;
use plotters::prelude::*;
use sfp_core::{GaussianNoise, Model, Policy};
use sfp_tasks::{Frame, Role, Shape, Snapshot, TaskKind};

use crate::run::episode_actions;
use crate::window::window_rows;

type Chart<'a, 'b> = ChartContext<'a, BitMapBackend<'b>, Cartesian2d<RangedCoordf32, RangedCoordf32>>;

fn draw_err<E: std::fmt::Debug>(e: E) -> anyhow::Error {
    anyhow!("drawing failed: {e:?}")
}

/// The agent's centre in a snapshot.
pub fn agent_position(snapshot: &Snapshot) -> Option<[f32; 2]> {
    snapshot.shapes.iter().find_map(|s| match s {
        Shape::Circle { center, role: Role::Agent, .. } => Some(*center),
        _ => None,
    })
}

/// Colour of window position `w` of `len`: a viridis-like ramp from dark purple to yellow.
pub fn position_colour(w: usize, len: usize) -> RGBColor {
    const STOPS: [(f32, [f32; 3]); 5] = [
        (0.0, [68.0, 1.0, 84.0]),
        (0.25, [59.0, 82.0, 139.0]),
        (0.5, [33.0, 145.0, 140.0]),
        (0.75, [94.0, 201.0, 98.0]),
        (1.0, [253.0, 231.0, 37.0]),
    ];
    let t = if len > 1 { w as f32 / (len - 1) as f32 } else { 0.0 };
    let i = STOPS.iter().rposition(|&(s, _)| s <= t).unwrap_or(0).min(STOPS.len() - 2);
    let (s0, c0) = STOPS[i];
    let (s1, c1) = STOPS[i + 1];
    let f = ((t - s0) / (s1 - s0)).clamp(0.0, 1.0);
    let mix = |k: usize| (c0[k] + f * (c1[k] - c0[k])).round() as u8;
    RGBColor(mix(0), mix(1), mix(2))
}

fn role_style(role: Role) -> ShapeStyle {
    match role {
        Role::Obstacle => RGBColor(110, 110, 110).filled(),
        Role::Goal => RGBColor(60, 170, 80).mix(0.35).filled(),
        Role::Object => RGBColor(70, 110, 180).mix(0.85).filled(),
        Role::Target => RGBColor(220, 40, 40).filled(),
        Role::Agent => RGBColor(235, 130, 20).filled(),
    }
}

/// A circle as a polygon in task coordinates (plotters' circles are sized in pixels).
fn circle_points(center: [f32; 2], radius: f32) -> Vec<(f32, f32)> {
    (0..32)
        .map(|i| {
            let a = i as f32 / 32.0 * std::f32::consts::TAU;
            (center[0] + radius * a.cos(), center[1] + radius * a.sin())
        })
        .collect()
}

fn chart_on<'a, 'b>(
    area: &'a DrawingArea<BitMapBackend<'b>, plotters::coord::Shift>,
    s: &Snapshot,
) -> Result<Chart<'a, 'b>> {
    let chart = ChartBuilder::on(area)
        .margin(8)
        .build_cartesian_2d(s.min[0]..s.max[0], s.min[1]..s.max[1])
        .map_err(draw_err)?;
    let border =
        [(s.min[0], s.min[1]), (s.max[0], s.min[1]), (s.max[0], s.max[1]), (s.min[0], s.max[1]), (s.min[0], s.min[1])];
    chart.plotting_area().draw(&PathElement::new(border, BLACK.stroke_width(1))).map_err(draw_err)?;
    Ok(chart)
}

/// Draws the shapes of `snapshot` (all of them, or without the commanded target), faded by
/// `alpha` (1 = as is).
fn draw_shapes(chart: &mut Chart<'_, '_>, snapshot: &Snapshot, with_target: bool, alpha: f64) -> Result<()> {
    let area = chart.plotting_area();
    for shape in &snapshot.shapes {
        let (points, role) = match shape {
            Shape::Circle { role: Role::Target, .. } if !with_target => continue,
            Shape::Circle { center, radius, role } => (circle_points(*center, *radius), *role),
            Shape::Polygon { points, role } => (points.iter().map(|p| (p[0], p[1])).collect(), *role),
        };
        let mut style = role_style(role);
        style.color = style.color.mix(alpha);
        area.draw(&Polygon::new(points.clone(), style)).map_err(draw_err)?;
        if role == Role::Goal {
            let mut outline = points;
            outline.push(outline[0]);
            let colour = RGBColor(40, 130, 60).mix(alpha);
            area.draw(&PathElement::new(outline, colour.stroke_width(1))).map_err(draw_err)?;
        }
    }
    Ok(())
}

fn draw_trail(chart: &mut Chart<'_, '_>, trail: &[[f32; 2]], width: u32) -> Result<()> {
    if trail.len() > 1 {
        let points: Vec<(f32, f32)> = trail.iter().map(|p| (p[0], p[1])).collect();
        chart.plotting_area().draw(&PathElement::new(points, BLACK.mix(0.8).stroke_width(width))).map_err(draw_err)?;
    }
    Ok(())
}

/// What [`window_picture`] drew.
#[derive(Clone, Debug, PartialEq)]
pub struct WindowPicture {
    /// Control steps of the episode.
    pub episode_steps: usize,
    /// Whether the episode succeeded.
    pub success: bool,
    /// The steps whose windows were drawn.
    pub drawn_steps: Vec<usize>,
    /// Rows per drawn window (W for the shifted sampler).
    pub rows: Vec<usize>,
}

/// One host rollout of `model` on `kind` from `seed` (noise `GaussianNoise::new(seed)`, as in
/// an evaluation), drawing the windows after the control steps `steps` (default: `windows`
/// steps evenly spaced over the episode) into a `size`×`size` PNG at `out`.
///
/// The actions and the drawn windows come from the same `sfp_core::Policy`.
pub fn window_picture(
    kind: TaskKind,
    model: &Model<'_>,
    seed: u64,
    steps: Option<&[usize]>,
    windows: usize,
    size: u32,
    out: &Path,
) -> Result<WindowPicture> {
    let d = model.config().action_dim as usize;
    let mut task = kind.make();
    let mut arena = vec![0.0f32; model.arena_len()];
    let mut policy = Policy::new(model, &mut arena)?;
    let mut noise = GaussianNoise::new(seed);
    let mut obs = task.reset(seed);
    let background = task.snapshot();
    let mut trail = Vec::new();
    let mut all_windows: Vec<([f32; 2], Vec<Vec<f32>>)> = Vec::new();
    let mut action = vec![0.0; d];
    while !task.done() {
        let agent = agent_position(&task.snapshot()).context("the task's snapshot has no agent")?;
        trail.push(agent);
        policy.step(&obs, &mut noise, &mut action).map_err(|e| anyhow!("step {}: {e}", task.steps()))?;
        all_windows.push((agent, window_rows(&policy, model)));
        obs = task.step(&action)?.observation;
    }
    trail.push(agent_position(&task.snapshot()).context("the task's snapshot has no agent")?);
    let episode_steps = all_windows.len();
    let drawn_steps: Vec<usize> = match steps {
        Some(list) => list.iter().copied().filter(|&s| s < episode_steps).collect(),
        None => evenly_spaced(episode_steps.saturating_sub(1), windows.max(1)),
    };
    if drawn_steps.is_empty() {
        bail!("none of the requested steps lies in the episode ({episode_steps} steps)");
    }

    let root = BitMapBackend::new(out, (size, size)).into_drawing_area();
    root.fill(&WHITE).map_err(draw_err)?;
    let mut chart = chart_on(&root, &background)?;
    draw_shapes(&mut chart, &background, false, 0.6)?;
    let last = task.snapshot();
    if kind != TaskKind::Reach {
        // Where the object ended up, outlined over the faded start.
        for shape in &last.shapes {
            if let Shape::Polygon { points, role: Role::Object } = shape {
                let mut outline: Vec<(f32, f32)> = points.iter().map(|p| (p[0], p[1])).collect();
                outline.push(outline[0]);
                chart
                    .plotting_area()
                    .draw(&PathElement::new(outline, RGBColor(30, 60, 140).stroke_width(2)))
                    .map_err(draw_err)?;
            }
        }
    }
    draw_trail(&mut chart, &trail, 2)?;
    let mut rows = Vec::new();
    for &step in &drawn_steps {
        let (agent, window) = &all_windows[step];
        rows.push(window.len());
        let len = model.config().window as usize;
        let offset = len - window.len();
        let area = chart.plotting_area();
        let mut previous = (agent[0], agent[1]);
        for (i, row) in window.iter().enumerate() {
            let point = (row[0], row[1]);
            let colour = position_colour(i + offset, len);
            area.draw(&PathElement::new(vec![previous, point], colour.mix(0.7).stroke_width(1))).map_err(draw_err)?;
            previous = point;
        }
        for (i, row) in window.iter().enumerate().rev() {
            let w = i + offset;
            let radius = 3 + (5 * w) as i32 / len.max(1) as i32;
            area.draw(&Circle::new((row[0], row[1]), radius, position_colour(w, len).filled())).map_err(draw_err)?;
        }
        area.draw(&Circle::new((agent[0], agent[1]), 5, BLACK.filled())).map_err(draw_err)?;
    }
    // Colour key in the top-left corner: window positions 0 … W−1, left to right.
    let len = model.config().window as usize;
    let cell = (size / 3 / len.max(1) as u32).max(2) as i32;
    for w in 0..len {
        let x = 12 + w as i32 * cell;
        root.draw(&Rectangle::new([(x, 12), (x + cell, 12 + 10)], position_colour(w, len).filled()))
            .map_err(draw_err)?;
    }
    root.present().map_err(draw_err)?;
    Ok(WindowPicture { episode_steps, success: task.success(), drawn_steps, rows })
}

/// A camera frame filling `area`, each pixel the frame's nearest one.
fn draw_frame(area: &DrawingArea<BitMapBackend<'_>, plotters::coord::Shift>, frame: &Frame) -> Result<()> {
    let (w, h) = area.dim_in_pixel();
    for y in 0..h {
        for x in 0..w {
            let (fy, fx) = (y as usize * frame.height / h as usize, x as usize * frame.width / w as usize);
            let at = (fy * frame.width + fx) * frame.channels;
            let p = &frame.pixels[at..at + frame.channels];
            let colour = if frame.channels >= 3 { RGBColor(p[0], p[1], p[2]) } else { RGBColor(p[0], p[0], p[0]) };
            area.draw_pixel((x as i32, y as i32), &colour).map_err(draw_err)?;
        }
    }
    Ok(())
}

/// `count` integers evenly spaced over `0 ..= last` (fewer if `last` is small).
fn evenly_spaced(last: usize, count: usize) -> Vec<usize> {
    let mut out: Vec<usize> = if count <= 1 {
        vec![0]
    } else {
        (0..count).map(|i| ((i * last) as f64 / (count - 1) as f64).round() as usize).collect()
    };
    out.dedup();
    out
}

/// What [`strip_picture`] drew.
#[derive(Clone, Debug, PartialEq)]
pub struct StripPicture {
    /// Control steps of the episode.
    pub episode_steps: usize,
    /// Whether the episode succeeded.
    pub success: bool,
    /// The step of each panel (0 = after the reset).
    pub frame_steps: Vec<usize>,
}

/// One episode of `kind` from `seed` — of the host policy `model`, or of the expert if
/// `None` — as `frames` (4–6) snapshots side by side, each `panel`×`panel` pixels; for a task
/// seen through a camera a second row shows the frame the policy saw at each of those steps
/// (scaled up, nearest pixel).
pub fn strip_picture(
    kind: TaskKind,
    model: Option<&Model<'_>>,
    seed: u64,
    frames: usize,
    panel: u32,
    out: &Path,
) -> Result<StripPicture> {
    if !(4..=6).contains(&frames) {
        bail!("a strip has 4 to 6 frames, not {frames}");
    }
    let actions = episode_actions(kind, model, seed)?;
    let episode_steps = actions.len();
    let frame_steps = evenly_spaced(episode_steps, frames);
    // Replay the episode (tasks are deterministic) and take the snapshots.
    let mut task = kind.make();
    task.reset(seed);
    let mut trail = vec![agent_position(&task.snapshot()).context("the task's snapshot has no agent")?];
    let mut snapshots = Vec::new();
    let mut camera = Vec::new();
    for (step, action) in actions.iter().map(Some).chain([None]).enumerate() {
        if frame_steps.contains(&step) {
            snapshots.push((task.snapshot(), trail.clone()));
            camera.extend(task.frame());
        }
        if let Some(action) = action {
            task.step(action)?;
            trail.push(agent_position(&task.snapshot()).context("the task's snapshot has no agent")?);
        }
    }
    let n = snapshots.len() as u32;
    let rows = if camera.is_empty() { 1 } else { 2 };
    let root = BitMapBackend::new(out, (panel * n, panel * rows)).into_drawing_area();
    root.fill(&WHITE).map_err(draw_err)?;
    let panels = root.split_evenly((rows as usize, n as usize));
    for (area, frame) in panels[n as usize..].iter().zip(&camera) {
        draw_frame(area, frame)?;
    }
    for (area, (snapshot, trail)) in panels.iter().zip(&snapshots) {
        let mut chart = chart_on(area, snapshot)?;
        draw_shapes(&mut chart, snapshot, true, 1.0)?;
        draw_trail(&mut chart, trail, 1)?;
        // Progress bar under each panel: the share of the episode elapsed.
        let (w, h) = area.dim_in_pixel();
        let filled = ((w as usize).saturating_sub(16) * snapshot.step).checked_div(episode_steps).unwrap_or(0);
        area.draw(&Rectangle::new([(8, h as i32 - 6), (8 + filled as i32, h as i32 - 3)], BLACK.mix(0.6).filled()))
            .map_err(draw_err)?;
    }
    root.present().map_err(draw_err)?;
    Ok(StripPicture { episode_steps, success: task.success(), frame_steps })
}
