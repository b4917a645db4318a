//! Renders the built-in demo scene to a PNG: `cargo run -p render --example render_demo -- OUT.png [HxW]`.

use render::{RenderConfig, Renderer, SceneView};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().collect();
    let out = args.get(1).map(String::as_str).unwrap_or("demo.png");
    let preset = args.get(2).map(String::as_str).unwrap_or("480x640");
    let cfg = RenderConfig::preset(preset)?;
    let mut renderer = Renderer::new(&cfg)?;
    let mut frame = vec![0u8; renderer.frame_bytes()];
    renderer.render_into(&SceneView::demo(), &mut frame)?;
    render::png_out::write_rgb_png(std::path::Path::new(out), cfg.width, cfg.height, &frame)?;
    Ok(())
}
