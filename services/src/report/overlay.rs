//! Drawing detected blobs on an image (the `--overlay` of `imsl blobs` and `imsl render`).

use image::{Rgb, RgbImage};
use imageproc::drawing::draw_hollow_circle_mut;

/// Colour of a blob that belongs to no highlighted aspect.
pub const BLOB: Rgb<u8> = Rgb([255, 40, 40]);
/// Colour of a blob matched to the believed aspect.
pub const ASPECT: Rgb<u8> = Rgb([40, 255, 40]);

/// One circle to draw: centre and radius in pixels, and its colour.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Mark {
    pub x: f32,
    pub y: f32,
    pub radius: f32,
    pub colour: Rgb<u8>,
}

/// Draws each mark as a hollow circle of its radius (at least one pixel) around its centre;
/// circles reaching past the border are clipped.
pub fn draw_marks(image: &mut RgbImage, marks: &[Mark]) {
    for m in marks {
        let centre = (m.x.round() as i32, m.y.round() as i32);
        let radius = (m.radius.round() as i32).max(1);
        draw_hollow_circle_mut(image, centre, radius, m.colour);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pixels_on_the_circle_are_coloured_and_pixels_off_it_unchanged() {
        let background = Rgb([7, 8, 9]);
        let mut image = RgbImage::from_pixel(40, 30, background);
        let mark = Mark {
            x: 20.0,
            y: 15.0,
            radius: 10.0,
            colour: ASPECT,
        };
        draw_marks(&mut image, &[mark]);
        for (x, y) in [(30, 15), (10, 15), (20, 5), (20, 25)] {
            assert_eq!(
                *image.get_pixel(x, y),
                ASPECT,
                "({x}, {y}) is on the circle"
            );
        }
        for (x, y) in [(20, 15), (25, 15), (0, 0), (39, 29), (33, 15)] {
            assert_eq!(*image.get_pixel(x, y), background, "({x}, {y}) is off it");
        }
        // Every changed pixel lies within a pixel of the circle.
        for (x, y, p) in image.enumerate_pixels() {
            if *p != background {
                let r = ((x as f32 - 20.0).powi(2) + (y as f32 - 15.0).powi(2)).sqrt();
                assert!((r - 10.0).abs() <= 1.0, "({x}, {y}) at radius {r}");
            }
        }
    }

    #[test]
    fn a_circle_past_the_border_is_clipped() {
        let mut image = RgbImage::from_pixel(10, 10, Rgb([0, 0, 0]));
        draw_marks(
            &mut image,
            &[Mark {
                x: 0.0,
                y: 0.0,
                radius: 5.0,
                colour: BLOB,
            }],
        );
        assert_eq!(*image.get_pixel(5, 0), BLOB);
        assert_eq!(*image.get_pixel(0, 5), BLOB);
    }
}
