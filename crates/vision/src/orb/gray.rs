//! 8-bit grayscale images: the only pixel format the extractor works on.

use std::path::Path;

use super::error::OrbError;

/// A row-major 8-bit grayscale image. Pixel `(x, y)` is `data[y * width + x]`; pixel (0, 0) is
/// the centre of the top-left pixel, as everywhere in lifemap.
#[derive(Clone, PartialEq, Eq)]
pub struct GrayImage {
    width: usize,
    height: usize,
    data: Vec<u8>,
}

impl std::fmt::Debug for GrayImage {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "GrayImage({}×{})", self.width, self.height)
    }
}

impl GrayImage {
    /// Wraps a row-major buffer; fails if `data.len() != width * height`.
    pub fn from_raw(width: usize, height: usize, data: Vec<u8>) -> Result<Self, OrbError> {
        if width.checked_mul(height) != Some(data.len()) {
            return Err(OrbError::BadBuffer { width, height, len: data.len() });
        }
        Ok(GrayImage { width, height, data })
    }

    /// An image filled with `value`.
    pub fn filled(width: usize, height: usize, value: u8) -> Self {
        GrayImage { width, height, data: vec![value; width * height] }
    }

    /// Decodes a PNG or JPEG file. Colour images are converted with OpenCV's `COLOR_RGB2GRAY`
    /// weights (0.299 R + 0.587 G + 0.114 B, same fixed-point rounding) so that features match
    /// what an OpenCV-based robot computes from the same file. 16-bit images (depth maps) are
    /// rejected rather than silently rescaled.
    pub fn open(path: impl AsRef<Path>) -> Result<Self, OrbError> {
        let path = path.as_ref();
        let decode_err = |source| OrbError::Decode { path: path.to_path_buf(), source };
        let reader = image::ImageReader::open(path)
            .map_err(|e| OrbError::io(path, e))?
            .with_guessed_format()
            .map_err(|e| OrbError::io(path, e))?;
        let img = reader.decode().map_err(decode_err)?;
        Self::from_dynamic(img).map_err(|bits| OrbError::NotEightBit { path: path.into(), bits })
    }

    /// Decodes PNG or JPEG bytes (e.g. a request body) as [`GrayImage::open`] decodes a file.
    /// Images wider or taller than `max_side` pixels are refused before their pixels are
    /// allocated, so a small compressed body cannot claim gigabytes.
    pub fn decode(bytes: &[u8], max_side: u32) -> Result<Self, OrbError> {
        let mut reader = image::ImageReader::new(std::io::Cursor::new(bytes))
            .with_guessed_format()
            .map_err(|e| OrbError::io("(memory)", e))?;
        let mut limits = image::Limits::default();
        limits.max_image_width = Some(max_side);
        limits.max_image_height = Some(max_side);
        reader.limits(limits);
        let img = reader.decode().map_err(OrbError::DecodeBytes)?;
        Self::from_dynamic(img)
            .map_err(|bits| OrbError::NotEightBit { path: "(memory)".into(), bits })
    }

    /// 8-bit luma as is, colour through [`rgb_to_gray`]; `Err(bits per sample)` otherwise.
    fn from_dynamic(img: image::DynamicImage) -> Result<Self, u16> {
        let bits = img.color().bits_per_pixel() / u16::from(img.color().channel_count());
        if bits != 8 {
            return Err(bits);
        }
        let (width, height) = (img.width() as usize, img.height() as usize);
        let data = match img {
            image::DynamicImage::ImageLuma8(g) => g.into_raw(),
            other => {
                other.to_rgb8().pixels().map(|p| rgb_to_gray(p.0[0], p.0[1], p.0[2])).collect()
            }
        };
        Ok(GrayImage { width, height, data })
    }

    #[inline]
    pub fn width(&self) -> usize {
        self.width
    }

    #[inline]
    pub fn height(&self) -> usize {
        self.height
    }

    #[inline]
    pub fn data(&self) -> &[u8] {
        &self.data
    }

    #[inline]
    pub(crate) fn data_mut(&mut self) -> &mut [u8] {
        &mut self.data
    }

    /// Pixel value; panics if out of bounds (internal callers guarantee bounds).
    #[inline]
    pub fn get(&self, x: usize, y: usize) -> u8 {
        self.data[y * self.width + x]
    }

    #[inline]
    pub fn row(&self, y: usize) -> &[u8] {
        &self.data[y * self.width..(y + 1) * self.width]
    }

    /// Bilinear resize to `width × height` (OpenCV's `INTER_LINEAR` with pixel-centre
    /// alignment, the same resampling as the pyramid). Upsampling a low-resolution camera ×2
    /// before extraction lets FAST find corners its 16-pixel circle misses at 160×120.
    /// `None` for a zero target size or an empty image.
    pub fn resized(&self, width: usize, height: usize) -> Option<GrayImage> {
        let nonempty = width > 0 && height > 0 && self.width > 0 && self.height > 0;
        nonempty.then(|| super::pyramid::resize_bilinear(self, width, height))
    }

    /// The image rotated by 90° clockwise (as displayed, y down), by exact pixel transposition:
    /// pixel `(x, y)` moves to `(height − 1 − y, x)`. Used to test rotation invariance.
    pub fn rotated_90_cw(&self) -> GrayImage {
        let (w, h) = (self.height, self.width);
        let mut data = vec![0u8; w * h];
        for y in 0..self.height {
            for x in 0..self.width {
                data[x * w + (self.height - 1 - y)] = self.get(x, y);
            }
        }
        GrayImage { width: w, height: h, data }
    }
}

/// OpenCV's fixed-point RGB→gray (`cv::cvtColor`, 14-bit coefficients 4899/9617/1868).
#[inline]
fn rgb_to_gray(r: u8, g: u8, b: u8) -> u8 {
    let y = (u32::from(r) * 4899 + u32::from(g) * 9617 + u32::from(b) * 1868 + (1 << 13)) >> 14;
    y.min(255) as u8
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gray_weights_match_opencv() {
        assert_eq!(rgb_to_gray(255, 255, 255), 255);
        assert_eq!(rgb_to_gray(0, 0, 0), 0);
        assert_eq!(rgb_to_gray(255, 0, 0), 76);
        assert_eq!(rgb_to_gray(0, 255, 0), 150);
        assert_eq!(rgb_to_gray(0, 0, 255), 29);
    }

    #[test]
    fn rotation_moves_pixels_as_documented() {
        let img = GrayImage::from_raw(3, 2, vec![1, 2, 3, 4, 5, 6]).unwrap();
        let r = img.rotated_90_cw();
        assert_eq!((r.width(), r.height()), (2, 3));
        // (x, y) -> (h - 1 - y, x)
        assert_eq!(r.get(1, 0), img.get(0, 0));
        assert_eq!(r.get(0, 2), img.get(2, 1));
        assert_eq!(r.rotated_90_cw().rotated_90_cw().rotated_90_cw(), img);
    }

    #[test]
    fn from_raw_rejects_wrong_length() {
        assert!(GrayImage::from_raw(3, 3, vec![0; 8]).is_err());
    }

    fn png(img: image::DynamicImage) -> Vec<u8> {
        let mut bytes = std::io::Cursor::new(Vec::new());
        img.write_to(&mut bytes, image::ImageFormat::Png).unwrap();
        bytes.into_inner()
    }

    #[test]
    fn decode_converts_colour_and_refuses_garbage_depth_and_oversize() {
        let rgb =
            image::RgbImage::from_fn(4, 3, |x, y| image::Rgb([255 * (x % 2) as u8, y as u8, 0]));
        let img = GrayImage::decode(&png(rgb.into()), 64).unwrap();
        assert_eq!((img.width(), img.height()), (4, 3));
        assert_eq!(img.get(1, 0), rgb_to_gray(255, 0, 0));
        assert_eq!(img.get(0, 2), rgb_to_gray(0, 2, 0));
        assert!(matches!(GrayImage::decode(b"not an image", 64), Err(OrbError::DecodeBytes(_))));
        let depth = image::ImageBuffer::<image::Luma<u16>, _>::new(4, 4);
        assert!(matches!(
            GrayImage::decode(&png(depth.into()), 64),
            Err(OrbError::NotEightBit { bits: 16, .. })
        ));
        let wide = image::GrayImage::new(65, 2);
        assert!(matches!(GrayImage::decode(&png(wide.into()), 64), Err(OrbError::DecodeBytes(_))));
    }
}
