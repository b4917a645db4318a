//! Foundation smoke test: the CPU adapter opens and draws a frame that is not one flat colour.

use render::{RenderConfig, Renderer, SceneView};

#[test]
fn smoke_frame_is_not_uniform() {
    let cfg = RenderConfig::preset("128x128").unwrap();
    let mut renderer = Renderer::new(&cfg).expect("a wgpu adapter (lavapipe) must be available");
    let mut frame = vec![0u8; renderer.frame_bytes()];
    renderer
        .render_into(&SceneView::demo(), &mut frame)
        .unwrap();
    let first = &frame[..3];
    let differing = frame.chunks_exact(3).filter(|p| *p != first).count();
    assert!(
        differing > frame.len() / 3 / 10,
        "only {differing} pixels differ from the first one"
    );
    let distinct: std::collections::BTreeSet<&[u8]> = frame.chunks_exact(3).collect();
    assert!(
        distinct.len() > 50,
        "only {} distinct colours",
        distinct.len()
    );
}
