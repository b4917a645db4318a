//! Set-of-Marks overlay: a numbered label on each visible object, drawn into the RGB frame
//! from the tag buffer (for the paper's GPT-4o + SoM baseline; off by default).

use crate::assemble::PixelOwner;
use crate::scene::SceneView;

/// One numbered label and the object it marks.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Mark {
    /// The number drawn, from 1, in order of object id.
    pub number: u32,
    /// `ObjectView::id`.
    pub object_id: u32,
    pub pixels: u32,
    /// Label centre in pixels (x right, y down): the centroid of the object's pixels.
    pub centre_px: [u32; 2],
}

/// Objects need this many pixels to get a mark, so slivers are not labelled.
const MIN_MARK_PIXELS: u64 = 6;

/// 3×5 bitmaps of the digits 0–9, one row per entry, the top bit of three is the left column.
const DIGITS: [[u8; 5]; 10] = [
    [0b111, 0b101, 0b101, 0b101, 0b111],
    [0b010, 0b110, 0b010, 0b010, 0b111],
    [0b111, 0b001, 0b111, 0b100, 0b111],
    [0b111, 0b001, 0b111, 0b001, 0b111],
    [0b101, 0b101, 0b111, 0b001, 0b001],
    [0b111, 0b100, 0b111, 0b001, 0b111],
    [0b111, 0b100, 0b111, 0b101, 0b111],
    [0b111, 0b001, 0b010, 0b010, 0b010],
    [0b111, 0b101, 0b111, 0b101, 0b111],
    [0b111, 0b101, 0b111, 0b001, 0b111],
];

/// Finds the visible objects in `tags` (H·W) and draws their numbers into `rgb` (H·W·3).
pub fn draw_marks(
    scene: &SceneView,
    tags: &[u32],
    width: usize,
    height: usize,
    rgb: &mut [u8],
) -> Vec<Mark> {
    let n = scene.objects.len();
    let mut sums = vec![(0u64, 0u64, 0u64); n];
    for (i, &tag) in tags.iter().enumerate() {
        if let PixelOwner::Object(o) = PixelOwner::from_tag(tag) {
            if let Some(s) = sums.get_mut(o) {
                s.0 += 1;
                s.1 += (i % width) as u64;
                s.2 += (i / width) as u64;
            }
        }
    }
    let mut visible: Vec<usize> = (0..n).filter(|&o| sums[o].0 >= MIN_MARK_PIXELS).collect();
    visible.sort_by_key(|&o| scene.objects[o].id);
    let scale = (height / 160).max(1);
    let mut marks = Vec::with_capacity(visible.len());
    for (k, &o) in visible.iter().enumerate() {
        let (count, sx, sy) = sums[o];
        let centre = [(sx / count) as u32, (sy / count) as u32];
        let number = k as u32 + 1;
        draw_label(rgb, width, height, centre, number, scale);
        marks.push(Mark {
            number,
            object_id: scene.objects[o].id,
            pixels: count as u32,
            centre_px: centre,
        });
    }
    marks
}

fn draw_label(
    rgb: &mut [u8],
    width: usize,
    height: usize,
    centre: [u32; 2],
    number: u32,
    scale: usize,
) {
    let text = number.to_string();
    let digit_w = 3 * scale;
    let gap = scale;
    let text_w = text.len() * digit_w + (text.len() - 1) * gap;
    let text_h = 5 * scale;
    let pad = scale;
    let box_w = text_w + 2 * pad;
    let box_h = text_h + 2 * pad;
    let x0 = (centre[0] as isize - box_w as isize / 2)
        .clamp(0, width.saturating_sub(box_w) as isize) as usize;
    let y0 = (centre[1] as isize - box_h as isize / 2)
        .clamp(0, height.saturating_sub(box_h) as isize) as usize;
    let mut put = |x: usize, y: usize, c: [u8; 3]| {
        if x < width && y < height {
            let p = (y * width + x) * 3;
            rgb[p..p + 3].copy_from_slice(&c);
        }
    };
    for y in y0..y0 + box_h {
        for x in x0..x0 + box_w {
            let edge = y == y0 || x == x0 || y + 1 == y0 + box_h || x + 1 == x0 + box_w;
            put(x, y, if edge { [0, 0, 0] } else { [255, 255, 255] });
        }
    }
    for (d, ch) in text.bytes().enumerate() {
        let glyph = DIGITS[(ch - b'0') as usize];
        let gx = x0 + pad + d * (digit_w + gap);
        for (row, bits) in glyph.iter().enumerate() {
            for col in 0..3 {
                if bits & (0b100 >> col) != 0 {
                    for dy in 0..scale {
                        for dx in 0..scale {
                            put(
                                gx + col * scale + dx,
                                y0 + pad + row * scale + dy,
                                [0, 0, 0],
                            );
                        }
                    }
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scene::ObjectView;

    #[test]
    fn marks_number_visible_objects_in_id_order() {
        let mut scene = SceneView::default();
        for id in [7u32, 3] {
            scene.objects.push(ObjectView {
                id,
                category: "cup".into(),
                rgb: [1, 2, 3],
                scale: 1.0,
                position: [0.0; 3],
                yaw: 0.0,
                held: false,
            });
        }
        let (w, h) = (32, 32);
        let mut tags = vec![0u32; w * h];
        for y in 4..10 {
            for x in 4..10 {
                tags[y * w + x] = 1; // object index 0, id 7
                tags[(y + 16) * w + x + 16] = 2; // object index 1, id 3
            }
        }
        let mut rgb = vec![128u8; w * h * 3];
        let marks = draw_marks(&scene, &tags, w, h, &mut rgb);
        assert_eq!(marks.len(), 2);
        assert_eq!((marks[0].number, marks[0].object_id), (1, 3));
        assert_eq!((marks[1].number, marks[1].object_id), (2, 7));
        assert!(rgb.contains(&0) && rgb.contains(&255));
    }
}
