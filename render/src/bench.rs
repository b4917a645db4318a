//! Render throughput benchmark: frames per second per core and CPU-ms per frame, single env
//! and batched, and the share of frame time spent on readback, against a draw-only baseline
//! measured in the same run.
//!
//! Method: each case renders the demo scene with per-env cameras and objects moving every
//! step (so dynamic instances are re-uploaded each frame, as in training). CPU time is the
//! whole process's, summed over its threads' scheduler run times (see [`process_cpu_s`]), so it
//! includes lavapipe's worker threads; "per core" divides frames by CPU seconds. The readback share is
//! `1 − cpu(draw only) / cpu(draw + readback)` for the same frames, and a baseline's speedup
//! `cpu(baseline) / cpu(measured)`; both are medians over (up to) 16 rounds of per-round ratios,
//! so that load from other processes, which comes in bursts on a shared machine, moves single
//! rounds. Within a round the paths run forwards over half its frames and backwards over the
//! rest, so a steady drift in the machine's speed cancels out of each ratio.
//!
//! With `baseline` set (default: the earlier renderer, with readback through a texture →
//! buffer copy, every part in full detail and interpolated shading everywhere) the same frames are also rendered by a second renderer using that path, in the
//! same interleaved rounds, and the report gives the measured path's speed as a ratio against
//! it.

use std::time::Instant;

use serde::{Deserialize, Serialize};

use crate::config::{RenderConfig, RgbPack};
use crate::renderer::{rgba_rows_to_rgb, RenderError, Renderer, RendererInitError};
use crate::scene::SceneView;

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct BenchConfig {
    /// Resolutions as (height, width).
    pub resolutions: Vec<(u32, u32)>,
    /// Envs per batched call.
    pub batch_envs: u32,
    /// Frames per measured case (after warm-up).
    pub frames: u32,
    pub warmup_frames: u32,
    pub hfov_deg: f32,
    /// The readback path measured (`Auto` resolves per adapter).
    pub rgb_pack: RgbPack,
    /// Coarse meshes below this projected radius (`RenderConfig::lod_px`).
    pub lod_px: f32,
    /// Also measure this path in the same rounds and report the ratio; `None` skips it.
    pub baseline: Option<BaselinePath>,
}

/// The renderer settings a baseline differs in.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BaselinePath {
    pub rgb_pack: RgbPack,
    pub lod_px: f32,
    /// `RenderConfig::flat_faceted`.
    pub flat_faceted: bool,
}

impl BaselinePath {
    /// "cpu, lod 0 px".
    pub fn name(&self) -> String {
        let shading = if self.flat_faceted { "" } else { ", smooth" };
        format!("{}, lod {} px{shading}", self.rgb_pack.name(), self.lod_px)
    }
}

impl Default for BenchConfig {
    fn default() -> BenchConfig {
        BenchConfig {
            resolutions: vec![(224, 224), (480, 640)],
            batch_envs: 16,
            frames: 960,
            warmup_frames: 32,
            hfov_deg: 90.0,
            rgb_pack: RgbPack::Auto,
            lod_px: RenderConfig::default().lod_px,
            // The earlier renderer: readback through a texture → buffer copy, full detail.
            baseline: Some(BaselinePath {
                rgb_pack: RgbPack::Cpu,
                lod_px: 0.0,
                flat_faceted: false,
            }),
        }
    }
}

/// One measured case.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CaseReport {
    /// "single" or "batched".
    pub mode: String,
    pub envs_per_call: u32,
    pub frames: u32,
    pub wall_s: f64,
    pub cpu_s: f64,
    pub fps_wall: f64,
    pub fps_per_core: f64,
    pub cpu_ms_per_frame: f64,
    /// Same frames drawn without copy or map (the baseline).
    pub draw_only_cpu_ms_per_frame: f64,
    /// Fraction of CPU time per frame spent on readback (the copies listed in `renderer`).
    pub readback_share: f64,
    /// The baseline path on the same frames, when compared.
    pub baseline: Option<BaselineReport>,
    /// Interleaved rounds the frames were split into (16 unless too few frames).
    #[serde(default)]
    pub rounds: u32,
    /// fps per core of the slowest and the quickest round: how much the machine's speed
    /// moved during the case (a shared VM's neighbours move it).
    #[serde(default)]
    pub round_fps_per_core: (f64, f64),
}

/// The baseline path measured in the same rounds as a case.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct BaselineReport {
    /// The baseline's settings, `Auto` resolved.
    pub path: BaselinePath,
    pub fps_per_core: f64,
    pub cpu_ms_per_frame: f64,
    pub readback_share: f64,
    /// The case's fps per core over the baseline's (> 1: the case is faster).
    pub speedup: f64,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ResolutionReport {
    pub height: u32,
    pub width: u32,
    pub rgb_pack: RgbPack,
    pub lod_px: f32,
    /// Share of drawn instances that took a coarse mesh, over the single-env case's warm-up
    /// frames.
    pub coarse_share: f64,
    /// Triangles submitted per frame, mean over the same frames.
    pub triangles_per_frame: f64,
    pub frame_bytes: usize,
    /// Wall time of the RGBA→RGB pack alone (into the caller's buffer, SIMD where
    /// available), measured directly: the direct path's only copy, the CPU path's second.
    pub pack_rgb_ms_per_frame: f64,
    /// The same with the portable word loop (`CpuScalar`).
    pub pack_rgb_scalar_ms_per_frame: f64,
    pub cases: Vec<CaseReport>,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct BenchReport {
    pub adapter: String,
    /// Cores the machine has; lavapipe spreads rasterisation over them.
    pub cores: usize,
    pub cpu_time_source: String,
    pub resolutions: Vec<ResolutionReport>,
}

#[derive(Debug, thiserror::Error)]
pub enum BenchError {
    #[error("opening the renderer at {height}x{width}: {source}")]
    Init {
        height: u32,
        width: u32,
        source: RendererInitError,
    },
    #[error("rendering at {height}x{width}: {source}")]
    Render {
        height: u32,
        width: u32,
        source: RenderError,
    },
    #[error("bench config: {0}")]
    Config(String),
}

/// Process CPU time (all threads, lavapipe's included) in seconds, where the OS reports it:
/// the sum of the threads' scheduler run times (nanoseconds), else `/proc/self/stat`'s
/// utime + stime (10 ms ticks, too coarse for short rounds).
pub fn process_cpu_s() -> Option<f64> {
    threads_run_time_s().or_else(process_ticks_s)
}

fn threads_run_time_s() -> Option<f64> {
    let mut total_ns: u64 = 0;
    for task in std::fs::read_dir("/proc/self/task").ok()? {
        let path = task.ok()?.path().join("schedstat");
        // A thread that exits between listing and reading has no file left: skip it.
        let Ok(text) = std::fs::read_to_string(path) else {
            continue;
        };
        total_ns += text.split_whitespace().next()?.parse::<u64>().ok()?;
    }
    Some(total_ns as f64 * 1e-9)
}

fn process_ticks_s() -> Option<f64> {
    let stat = std::fs::read_to_string("/proc/self/stat").ok()?;
    let after_name = &stat[stat.rfind(')')? + 1..];
    let fields: Vec<&str> = after_name.split_whitespace().collect();
    // Fields 14 and 15 of proc(5) (utime, stime) are 11 and 12 after the command name.
    let utime: f64 = fields.get(11)?.parse().ok()?;
    let stime: f64 = fields.get(12)?.parse().ok()?;
    // /proc reports in USER_HZ, which Linux fixes at 100 for user space.
    Some((utime + stime) / 100.0)
}

struct Meter {
    wall: Instant,
    cpu: Option<f64>,
}

impl Meter {
    fn start() -> Meter {
        Meter {
            wall: Instant::now(),
            cpu: process_cpu_s(),
        }
    }

    /// (wall seconds, CPU seconds; wall again where CPU time is unavailable).
    fn stop(&self) -> (f64, f64) {
        let wall = self.wall.elapsed().as_secs_f64();
        let cpu = match (self.cpu, process_cpu_s()) {
            (Some(a), Some(b)) => b - a,
            _ => wall,
        };
        (wall, cpu.max(1e-9))
    }
}

/// Env `env`'s scene at step `step`: the demo room seen from a per-env camera, objects nudged.
pub fn bench_scene(env: u32, step: u32) -> SceneView {
    let mut scene = SceneView::demo();
    let phase = env as f32 * 0.37 + step as f32 * 0.02;
    scene.camera.yaw += 0.25 * phase.sin();
    scene.camera.eye[0] += 0.2 * (phase * 0.7).cos();
    for (i, object) in scene.objects.iter_mut().enumerate() {
        object.yaw += 0.05 * step as f32 + i as f32;
    }
    scene
}

pub fn run(cfg: &BenchConfig) -> Result<BenchReport, BenchError> {
    if cfg.frames == 0 {
        return Err(BenchError::Config("frames must be > 0".into()));
    }
    if cfg.batch_envs < 2 {
        // With 1 the "batched" case would repeat the single-env one, and the fps goals
        // (for batched calls) would judge it.
        return Err(BenchError::Config(format!(
            "batch_envs is {}: it must be at least 2 (the single-env case is always measured)",
            cfg.batch_envs
        )));
    }
    let mut report = BenchReport {
        adapter: String::new(),
        cores: std::thread::available_parallelism().map_or(1, |n| n.get()),
        cpu_time_source: if threads_run_time_s().is_some() {
            "/proc/self/task/*/schedstat (all threads)".into()
        } else if process_ticks_s().is_some() {
            "/proc/self/stat utime+stime (all threads)".into()
        } else {
            "wall clock (no per-process CPU time on this OS)".into()
        },
        resolutions: Vec::new(),
    };
    for &(height, width) in &cfg.resolutions {
        let render_cfg = RenderConfig {
            hfov_deg: cfg.hfov_deg,
            max_envs_per_pass: cfg.batch_envs,
            rgb_pack: cfg.rgb_pack,
            lod_px: cfg.lod_px,
            ..RenderConfig::default().with_resolution(height, width)
        };
        let open = |render_cfg: &RenderConfig| {
            Renderer::new(render_cfg).map_err(|source| BenchError::Init {
                height,
                width,
                source,
            })
        };
        let mut renderer = open(&render_cfg)?;
        let mut baseline = match cfg.baseline {
            Some(path) => Some(open(&RenderConfig {
                rgb_pack: path.rgb_pack,
                lod_px: path.lod_px,
                flat_faceted: path.flat_faceted,
                ..render_cfg.clone()
            })?),
            None => None,
        };
        report.adapter = renderer.adapter_name().to_string();
        let render_err = |source| BenchError::Render {
            height,
            width,
            source,
        };
        let mut cases = Vec::new();
        // Instances drawn and drawn coarse, over the single-env case's warm-up frames.
        let (mut drawn, mut coarse, mut triangles, mut counted) = (0u64, 0u64, 0u64, 0u64);
        for envs in [1, cfg.batch_envs] {
            let calls = cfg.frames.div_ceil(envs);
            let warm_calls = cfg.warmup_frames.div_ceil(envs).max(1);
            let scenes_at = |step: u32| -> Vec<SceneView> {
                (0..envs).map(|env| bench_scene(env, step)).collect()
            };
            // Scene building is the caller's work in training; prepare it outside the timing.
            let steps: Vec<Vec<SceneView>> = (0..calls.min(64)).map(scenes_at).collect();
            let scenes = |step: u32| &steps[step as usize % steps.len()];
            let mut frames = vec![0u8; renderer.frame_bytes() * envs as usize];
            for step in 0..warm_calls {
                let stats = renderer
                    .render_batch_contiguous(scenes(step), &mut frames)
                    .map_err(render_err)?;
                if envs == 1 {
                    drawn += stats.iter().map(|s| s.instances as u64).sum::<u64>();
                    coarse += stats.iter().map(|s| s.coarse_instances as u64).sum::<u64>();
                    triangles += stats.iter().map(|s| s.triangles as u64).sum::<u64>();
                    counted += stats.len() as u64;
                }
                if let Some(b) = baseline.as_mut() {
                    b.render_batch_contiguous(scenes(step), &mut frames)
                        .map_err(render_err)?;
                }
            }

            // Full frames, the baseline path and each path's draw-only frames alternate in
            // short rounds, so load that other processes put on the machine hits all alike.
            let rounds = ROUNDS.min(calls / 2).max(1);
            // CPU seconds per round: [full, draw only, baseline full, baseline draw only].
            let mut per_round: Vec<[f64; 4]> = Vec::with_capacity(rounds as usize);
            // Frames per round, for each round's own fps.
            let mut round_frames: Vec<f64> = Vec::with_capacity(rounds as usize);
            let mut wall_s = 0.0;
            for round in 0..rounds {
                let steps = (round * calls / rounds)..((round + 1) * calls / rounds);
                let mid = steps.start + (steps.end - steps.start) / 2;
                let mut cpu = [0.0; 4];
                // The paths run forwards over the round's first half and backwards over its
                // second (A B C D, then D C B A), so a steady drift in the machine's speed
                // weighs them all alike.
                for (half, order) in [
                    (steps.start..mid, [0, 1, 2, 3]),
                    (mid..steps.end, [3, 2, 1, 0]),
                ] {
                    for k in order {
                        let meter = Meter::start();
                        for step in half.clone() {
                            let scenes = scenes(step);
                            match (k, baseline.as_mut()) {
                                (0, _) => renderer
                                    .render_batch_contiguous(scenes, &mut frames)
                                    .map(drop),
                                (1, _) => renderer.render_batch_without_readback(scenes),
                                (2, Some(b)) => {
                                    b.render_batch_contiguous(scenes, &mut frames).map(drop)
                                }
                                (_, Some(b)) => b.render_batch_without_readback(scenes),
                                (_, None) => Ok(()),
                            }
                            .map_err(render_err)?;
                        }
                        let (wall, used) = meter.stop();
                        if k == 0 {
                            wall_s += wall;
                        }
                        cpu[k] += used;
                    }
                }
                per_round.push(cpu);
                round_frames.push(f64::from((steps.end - steps.start) * envs));
            }
            let total = |k: usize| per_round.iter().map(|r| r[k]).sum::<f64>();
            let (cpu_s, base_cpu_s) = (total(0), total(2));
            // Ratios are medians of per-round ratios: a burst of outside load that lands in
            // one round moves that round's ratio, not the result.
            let ratio = |f: &dyn Fn(&[f64; 4]) -> f64| median(per_round.iter().map(f).collect());
            let readback_share = ratio(&|r| 1.0 - r[1] / r[0]).max(0.0);
            let base_readback_share = ratio(&|r| 1.0 - r[3] / r[2]).max(0.0);
            let speedup = ratio(&|r| r[2] / r[0]);
            let draw_cpu_s = total(1);
            let n = (calls * envs) as f64;
            let fps_per_core = n / cpu_s;
            let round_fps = per_round.iter().zip(&round_frames).map(|(r, f)| f / r[0]);
            let round_fps_per_core = round_fps.fold((f64::INFINITY, 0.0), |(lo, hi), x| {
                (lo.min(x), f64::max(hi, x))
            });
            let baseline_report = baseline.as_ref().map(|b| BaselineReport {
                path: BaselinePath {
                    rgb_pack: b.rgb_pack(),
                    lod_px: b.config().lod_px,
                    flat_faceted: b.config().flat_faceted,
                },
                fps_per_core: n / base_cpu_s,
                cpu_ms_per_frame: base_cpu_s * 1e3 / n,
                readback_share: base_readback_share,
                speedup,
            });
            cases.push(CaseReport {
                mode: if envs == 1 { "single" } else { "batched" }.into(),
                envs_per_call: envs,
                frames: calls * envs,
                wall_s,
                cpu_s,
                fps_wall: n / wall_s,
                fps_per_core,
                cpu_ms_per_frame: cpu_s * 1e3 / n,
                draw_only_cpu_ms_per_frame: draw_cpu_s * 1e3 / n,
                readback_share,
                baseline: baseline_report,
                rounds,
                round_fps_per_core,
            });
            tracing::info!(height, width, envs, fps_per_core, "render bench case");
        }
        let pack_rgb_ms_per_frame = time_pack(width, height, cfg.frames.min(200), true);
        let pack_rgb_scalar_ms_per_frame = time_pack(width, height, cfg.frames.min(200), false);
        report.resolutions.push(ResolutionReport {
            height,
            width,
            rgb_pack: renderer.rgb_pack(),
            lod_px: cfg.lod_px,
            coarse_share: coarse as f64 / drawn.max(1) as f64,
            triangles_per_frame: triangles as f64 / counted.max(1) as f64,
            frame_bytes: renderer.frame_bytes(),
            pack_rgb_ms_per_frame,
            pack_rgb_scalar_ms_per_frame,
            cases,
        });
    }
    Ok(report)
}

/// Rounds a case's frames are split into, when it has at least two calls a round.
const ROUNDS: u32 = 16;

/// The middle value (the mean of the middle two for an even count); NaN for none.
fn median(mut values: Vec<f64>) -> f64 {
    values.sort_by(f64::total_cmp);
    match values.len() {
        0 => f64::NAN,
        n if n % 2 == 1 => values[n / 2],
        n => 0.5 * (values[n / 2 - 1] + values[n / 2]),
    }
}

/// The RGBA→RGB pack alone, on a buffer shaped like a padded staging buffer.
fn time_pack(width: u32, height: u32, frames: u32, simd: bool) -> f64 {
    let padded = (width * 4).div_ceil(wgpu::COPY_BYTES_PER_ROW_ALIGNMENT)
        * wgpu::COPY_BYTES_PER_ROW_ALIGNMENT;
    let src: Vec<u8> = (0..padded as usize * height as usize)
        .map(|i| (i % 251) as u8)
        .collect();
    let mut out = vec![0u8; width as usize * height as usize * 3];
    let start = Instant::now();
    for _ in 0..frames.max(1) {
        rgba_rows_to_rgb(
            std::hint::black_box(&src),
            padded as usize,
            width as usize * 4,
            &mut out,
            simd,
        );
        std::hint::black_box(&mut out);
    }
    start.elapsed().as_secs_f64() * 1e3 / frames.max(1) as f64
}

impl BenchReport {
    /// A plain-text table, one line per case.
    pub fn table(&self) -> String {
        let mut s = format!(
            "render bench on {} ({} cores; CPU time from {})\n",
            self.adapter, self.cores, self.cpu_time_source
        );
        s.push_str(&format!(
            "{:>9} {:>15} {:>8} {:>5} {:>7} {:>10} {:>9} {:>12} {:>12} {:>9} | {:>15} {:>8} {:>9} {:>8}\n",
            "HxW",
            "pack, lod",
            "mode",
            "envs",
            "frames",
            "fps(wall)",
            "fps/core",
            "CPU-ms/frame",
            "draw-only ms",
            "readback",
            "baseline",
            "fps/core",
            "readback",
            "speedup"
        ));
        for r in &self.resolutions {
            let name = format!("{}x{}", r.height, r.width);
            for c in &r.cases {
                let base = match &c.baseline {
                    Some(b) => format!(
                        "{:>15} {:>8.0} {:>8.1}% {:>7.2}x",
                        b.path.name(),
                        b.fps_per_core,
                        b.readback_share * 100.0,
                        b.speedup
                    ),
                    None => format!("{:>15} {:>8} {:>9} {:>8}", "-", "-", "-", "-"),
                };
                s.push_str(&format!(
                    "{:>9} {:>15} {:>8} {:>5} {:>7} {:>10.0} {:>9.0} {:>12.3} {:>12.3} {:>8.1}% | {}\n",
                    name,
                    format!("{}, lod {} px", r.rgb_pack.name(), r.lod_px),
                    c.mode,
                    c.envs_per_call,
                    c.frames,
                    c.fps_wall,
                    c.fps_per_core,
                    c.cpu_ms_per_frame,
                    c.draw_only_cpu_ms_per_frame,
                    c.readback_share * 100.0,
                    base
                ));
            }
            s.push_str(&format!(
                "{:>9} CPU RGBA->RGB pack alone: {:.3} ms/frame SIMD, {:.3} scalar; \
                 {:.0} triangles a frame, {:.0}% of drawn instances coarse\n",
                name,
                r.pack_rgb_ms_per_frame,
                r.pack_rgb_scalar_ms_per_frame,
                r.triangles_per_frame,
                r.coarse_share * 100.0
            ));
            let spread: Vec<String> = r
                .cases
                .iter()
                .map(|c| {
                    format!(
                        "{} {:.0}-{:.0}",
                        c.mode, c.round_fps_per_core.0, c.round_fps_per_core.1
                    )
                })
                .collect();
            s.push_str(&format!(
                "{:>9} fps/core of the slowest and quickest round: {}\n",
                name,
                spread.join(", ")
            ));
            for c in r.cases.iter().filter(|c| c.rounds < ROUNDS) {
                s.push_str(&format!(
                    "{:>9} note: the {} case had {} frames, {} round(s) of the {ROUNDS} wanted: \
                     its ratios and goals are not robust (--frames {} or more gives {ROUNDS})\n",
                    name,
                    c.mode,
                    c.frames,
                    c.rounds,
                    2 * ROUNDS * c.envs_per_call
                ));
            }
            if let Some(goal) = goal_fps(r.height, r.width) {
                // The fps goal is for batched calls, the way an actor renders its envs.
                let batched = r
                    .cases
                    .iter()
                    .filter(|c| c.mode == "batched")
                    .map(|c| c.fps_per_core)
                    .fold(0.0, f64::max);
                let worst_share = r.cases.iter().map(|c| c.readback_share).fold(0.0, f64::max);
                s.push_str(&format!(
                    "{:>9} goals: fps/core >= {goal} batched ({batched:.0}: {}), readback < 10% \
                     (worst {:.1}%: {})\n",
                    name,
                    if batched >= goal as f64 {
                        "met"
                    } else {
                        "not met"
                    },
                    worst_share * 100.0,
                    if worst_share < 0.10 { "met" } else { "not met" },
                ));
            }
        }
        s
    }
}

/// The lavapipe throughput goals, per core, for batched calls.
pub fn goal_fps(height: u32, width: u32) -> Option<u32> {
    match (height, width) {
        (224, 224) => Some(1200),
        (480, 640) => Some(300),
        _ => None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn median_takes_the_middle_and_ignores_one_outlier() {
        assert_eq!(median(vec![3.0, 1.0, 2.0]), 2.0);
        assert_eq!(median(vec![4.0, 1.0, 3.0, 2.0]), 2.5);
        assert_eq!(median(vec![0.1, 0.1, 0.1, 9.0, 0.1]), 0.1);
        assert!(median(Vec::new()).is_nan());
    }

    #[test]
    fn a_batch_of_one_is_refused_before_any_rendering() {
        let cfg = BenchConfig {
            batch_envs: 1,
            ..BenchConfig::default()
        };
        let err = run(&cfg).expect_err("batch 1 would repeat the single-env case");
        assert!(matches!(err, BenchError::Config(_)), "{err}");
        assert!(err.to_string().contains("at least 2"), "{err}");
    }

    fn case(mode: &str, envs: u32, frames: u32, rounds: u32) -> CaseReport {
        CaseReport {
            mode: mode.into(),
            envs_per_call: envs,
            frames,
            wall_s: 1.0,
            cpu_s: 1.0,
            fps_wall: 1000.0,
            fps_per_core: 1000.0,
            cpu_ms_per_frame: 1.0,
            draw_only_cpu_ms_per_frame: 0.95,
            readback_share: 0.05,
            baseline: None,
            rounds,
            round_fps_per_core: (900.0, 1100.0),
        }
    }

    fn report(cases: Vec<CaseReport>) -> BenchReport {
        BenchReport {
            adapter: "test".into(),
            cores: 2,
            cpu_time_source: "test".into(),
            resolutions: vec![ResolutionReport {
                height: 224,
                width: 224,
                rgb_pack: RgbPack::Cpu,
                lod_px: 7.5,
                coarse_share: 0.0,
                triangles_per_frame: 0.0,
                frame_bytes: 224 * 224 * 3,
                pack_rgb_ms_per_frame: 0.0,
                pack_rgb_scalar_ms_per_frame: 0.0,
                cases,
            }],
        }
    }

    #[test]
    fn table_prints_round_spread_and_flags_too_few_rounds() {
        let full = report(vec![
            case("single", 1, 960, 16),
            case("batched", 16, 960, 16),
        ]);
        let text = full.table();
        assert!(text.contains("single 900-1100, batched 900-1100"), "{text}");
        assert!(!text.contains("not robust"), "{text}");
        let short = report(vec![case("single", 1, 4, 2), case("batched", 16, 16, 1)]);
        let text = short.table();
        assert!(
            text.contains("the single case had 4 frames, 2 round(s)"),
            "{text}"
        );
        assert!(text.contains("--frames 32 or more"), "{text}");
        assert!(
            text.contains("the batched case had 16 frames, 1 round(s)"),
            "{text}"
        );
        assert!(text.contains("--frames 512 or more"), "{text}");
    }
}
