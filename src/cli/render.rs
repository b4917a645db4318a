//! `askact render --split S --episode I [--step K] --out frame.png`: what the robot sees
//! in a generated episode, after K steps of the scripted expert.

use std::path::PathBuf;

use anyhow::Context;

#[derive(Debug, clap::Args)]
pub struct Args {
    /// train, unseen_scenes or unseen_tasks.
    #[arg(long, default_value = "train")]
    pub split: String,
    /// Episode index in the split's generated sequence.
    #[arg(long, default_value_t = 0)]
    pub episode: usize,
    /// Dataset seed (as for `askact dataset generate`).
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Let the scripted expert act this many steps first.
    #[arg(long, default_value_t = 0)]
    pub step: usize,
    /// Resolution preset: 128x128, 224x224 or 480x640.
    #[arg(long, default_value = "480x640")]
    pub preset: String,
    /// Numbered Set-of-Marks labels on visible objects.
    #[arg(long)]
    pub marks: bool,
    #[arg(long, default_value = "frame.png")]
    pub out: PathBuf,
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let split: sim::Split = serde_json::from_value(serde_json::Value::String(args.split.clone()))
        .with_context(|| {
        format!(
            "unknown split {:?} (train, unseen_scenes, unseen_tasks)",
            args.split
        )
    })?;
    let sim_cfg = sim::SimConfig::default();
    let episodes = sim::generate_episodes(split, args.episode + 1, args.seed, &sim_cfg)?;
    let spec = episodes
        .get(args.episode)
        .with_context(|| format!("split {} has no episode {}", args.split, args.episode))?;
    let mut env = sim::Env::new(spec, &sim_cfg)?;
    let mut done = false;
    for _ in 0..args.step {
        if done {
            break;
        }
        let action = env.expert_action();
        let outcome = env.step_with_oracle(&action);
        eprintln!("{action} -> reward {:.2}", outcome.reward);
        done = outcome.done || outcome.truncated;
    }
    let render_cfg = render::RenderConfig {
        hfov_deg: sim_cfg.hfov_deg,
        set_of_marks: args.marks,
        ..render::RenderConfig::preset(&args.preset)?
    };
    let mut renderer = render::Renderer::new(&render_cfg).context("opening the renderer")?;
    let scene = scene_view::scene_view(env.world());
    let mut frame = vec![0u8; renderer.frame_bytes()];
    renderer.render_into(&scene, &mut frame)?;
    render::png_out::write_rgb_png(&args.out, render_cfg.width, render_cfg.height, &frame)?;
    println!("wrote {}: {}", args.out.display(), env.instruction());
    println!("{}", env.observation_text());
    Ok(())
}
