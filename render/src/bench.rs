//! Render throughput benchmark: frames per second per core and CPU-ms per frame, single env
//! and batched, and the share of frame time spent on readback, against a draw-only baseline
//! measured in the same run.
//!
//! Method: each case renders the demo scene with per-env cameras and objects moving every
//! step (so dynamic instances are re-uploaded each frame, as in training). CPU time is the
//! whole process's user + system time from `/proc/self/stat`, which includes lavapipe's
//! worker threads; "per core" divides frames by CPU seconds. The readback share is
//! `1 − cpu(draw only) / cpu(draw + copy + RGB pack)` for the same frames.

use std::time::Instant;

use serde::{Deserialize, Serialize};

use crate::config::RenderConfig;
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
}

impl Default for BenchConfig {
    fn default() -> BenchConfig {
        BenchConfig {
            resolutions: vec![(224, 224), (480, 640)],
            batch_envs: 16,
            frames: 960,
            warmup_frames: 32,
            hfov_deg: 90.0,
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
    /// Fraction of CPU time per frame spent on copy 1 + copy 2 (see `renderer`).
    pub readback_share: f64,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ResolutionReport {
    pub height: u32,
    pub width: u32,
    pub frame_bytes: usize,
    /// CPU time of copy 2 alone (RGBA→RGB into the caller's buffer), measured directly.
    pub pack_rgb_ms_per_frame: f64,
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

/// Process CPU time (user + system, all threads) in seconds, where the OS reports it.
fn process_cpu_s() -> Option<f64> {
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
    if cfg.frames == 0 || cfg.batch_envs == 0 {
        return Err(BenchError::Config(
            "frames and batch_envs must be > 0".into(),
        ));
    }
    let mut report = BenchReport {
        adapter: String::new(),
        cores: std::thread::available_parallelism().map_or(1, |n| n.get()),
        cpu_time_source: if process_cpu_s().is_some() {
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
            ..RenderConfig::default().with_resolution(height, width)
        };
        let mut renderer = Renderer::new(&render_cfg).map_err(|source| BenchError::Init {
            height,
            width,
            source,
        })?;
        report.adapter = renderer.adapter_name().to_string();
        let render_err = |source| BenchError::Render {
            height,
            width,
            source,
        };
        let mut cases = Vec::new();
        for envs in [1, cfg.batch_envs] {
            let calls = cfg.frames.div_ceil(envs);
            let warm_calls = cfg.warmup_frames.div_ceil(envs).max(1);
            let scenes_at = |step: u32| -> Vec<SceneView> {
                (0..envs).map(|env| bench_scene(env, step)).collect()
            };
            // Scene building is the caller's work in training; prepare it outside the timing.
            let steps: Vec<Vec<SceneView>> = (0..calls.min(64)).map(scenes_at).collect();
            let mut frames = vec![0u8; renderer.frame_bytes() * envs as usize];
            for step in 0..warm_calls {
                renderer
                    .render_batch_contiguous(&steps[step as usize % steps.len()], &mut frames)
                    .map_err(render_err)?;
            }
            // Full frames and the draw-only baseline alternate in rounds, so load that other
            // processes put on the machine hits both alike.
            let rounds = 4u32;
            let (mut wall_s, mut cpu_s, mut draw_cpu_s) = (0.0, 0.0, 0.0);
            for round in 0..rounds {
                let steps_in_round = (round * calls / rounds)..((round + 1) * calls / rounds);
                let meter = Meter::start();
                for step in steps_in_round.clone() {
                    renderer
                        .render_batch_contiguous(&steps[step as usize % steps.len()], &mut frames)
                        .map_err(render_err)?;
                }
                let (wall, cpu) = meter.stop();
                wall_s += wall;
                cpu_s += cpu;
                let meter = Meter::start();
                for step in steps_in_round {
                    renderer
                        .render_batch_without_readback(&steps[step as usize % steps.len()])
                        .map_err(render_err)?;
                }
                draw_cpu_s += meter.stop().1;
            }
            let n = (calls * envs) as f64;
            cases.push(CaseReport {
                mode: if envs == 1 { "single" } else { "batched" }.into(),
                envs_per_call: envs,
                frames: calls * envs,
                wall_s,
                cpu_s,
                fps_wall: n / wall_s,
                fps_per_core: n / cpu_s,
                cpu_ms_per_frame: cpu_s * 1e3 / n,
                draw_only_cpu_ms_per_frame: draw_cpu_s * 1e3 / n,
                readback_share: (1.0 - draw_cpu_s / cpu_s).max(0.0),
            });
            tracing::info!(
                height,
                width,
                envs,
                fps_per_core = n / cpu_s,
                "render bench case"
            );
        }
        let pack_rgb_ms_per_frame = time_pack(width, height, cfg.frames.min(200));
        report.resolutions.push(ResolutionReport {
            height,
            width,
            frame_bytes: renderer.frame_bytes(),
            pack_rgb_ms_per_frame,
            cases,
        });
    }
    Ok(report)
}

/// Copy 2 alone, on a buffer shaped like the staging buffer.
fn time_pack(width: u32, height: u32, frames: u32) -> f64 {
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
            "{:>9} {:>8} {:>5} {:>7} {:>10} {:>11} {:>12} {:>13} {:>10}\n",
            "HxW",
            "mode",
            "envs",
            "frames",
            "fps(wall)",
            "fps/core",
            "CPU-ms/frame",
            "draw-only ms",
            "readback"
        ));
        for r in &self.resolutions {
            for c in &r.cases {
                s.push_str(&format!(
                    "{:>9} {:>8} {:>5} {:>7} {:>10.0} {:>11.0} {:>12.3} {:>13.3} {:>9.1}%\n",
                    format!("{}x{}", r.height, r.width),
                    c.mode,
                    c.envs_per_call,
                    c.frames,
                    c.fps_wall,
                    c.fps_per_core,
                    c.cpu_ms_per_frame,
                    c.draw_only_cpu_ms_per_frame,
                    c.readback_share * 100.0
                ));
            }
            s.push_str(&format!(
                "{:>9} RGBA->RGB pack alone: {:.3} ms/frame\n",
                format!("{}x{}", r.height, r.width),
                r.pack_rgb_ms_per_frame
            ));
        }
        s
    }
}
