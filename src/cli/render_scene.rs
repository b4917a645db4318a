//! `askact render-scene --out frame.png`: render the built-in demo room to a PNG (a quick look
//! at the renderer without sim; `askact render --split S --episode I` renders real episodes).

use anyhow::Context;

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Where to write the PNG.
    #[arg(long, default_value = "frame.png")]
    pub out: std::path::PathBuf,
    /// Resolution preset (H x W): 128x128, 224x224 or 480x640.
    #[arg(long, default_value = "480x640")]
    pub preset: String,
    /// Horizontal field of view, degrees.
    #[arg(long, default_value_t = 90.0)]
    pub hfov_deg: f32,
    /// Draw numbered Set-of-Marks labels on visible objects.
    #[arg(long)]
    pub marks: bool,
    /// Show the fridge and cabinet open.
    #[arg(long)]
    pub open: bool,
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let cfg = render::RenderConfig {
        hfov_deg: args.hfov_deg,
        set_of_marks: args.marks,
        ..render::RenderConfig::preset(&args.preset)?
    };
    let mut renderer = render::Renderer::new(&cfg).context("opening the renderer")?;
    let mut scene = render::SceneView::demo();
    for r in &mut scene.receptacles {
        if r.articulated {
            r.is_open = args.open;
        }
    }
    let mut frame = vec![0u8; renderer.frame_bytes()];
    let stats = renderer.render_into(&scene, &mut frame)?;
    render::png_out::write_rgb_png(&args.out, cfg.width, cfg.height, &frame)?;
    println!(
        "wrote {} ({}x{} on {}, {} instances, {} draw calls)",
        args.out.display(),
        cfg.height,
        cfg.width,
        renderer.adapter_name(),
        stats.instances,
        stats.draw_calls
    );
    for m in &stats.marks {
        println!(
            "mark {} = object {} ({} px)",
            m.number, m.object_id, m.pixels
        );
    }
    Ok(())
}
