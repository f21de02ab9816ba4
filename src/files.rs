//! Writing files so that no reader ever sees half of one: the bytes go to a sibling
//! `NAME.tmp`, are synced, and the temporary is renamed over `NAME`.

use std::io::Write;
use std::path::{Path, PathBuf};

/// The temporary sibling `NAME.tmp` of `path`.
pub fn tmp_sibling(path: &Path) -> PathBuf {
    let mut name = path.file_name().unwrap_or_default().to_os_string();
    name.push(".tmp");
    path.with_file_name(name)
}

/// Writes `bytes` to `path` atomically; on failure the temporary is removed.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> std::io::Result<()> {
    let tmp = tmp_sibling(path);
    let result = std::fs::File::create(&tmp)
        .and_then(|mut f| f.write_all(bytes).and_then(|_| f.sync_all()))
        .and_then(|_| std::fs::rename(&tmp, path));
    if result.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    result
}

/// Why [`write_png`] wrote nothing (the caller names the file).
#[derive(Debug, thiserror::Error, miette::Diagnostic)]
pub enum PngError {
    #[error(transparent)]
    Encode(#[from] image::ImageError),
    #[error(transparent)]
    Write(#[from] std::io::Error),
}

/// Encodes an image as PNG and writes it atomically.
pub fn write_png<P>(
    picture: &image::ImageBuffer<P, Vec<P::Subpixel>>,
    path: &Path,
) -> Result<(), PngError>
where
    P: image::PixelWithColorType,
    [P::Subpixel]: image::EncodableLayout,
{
    let mut bytes = std::io::Cursor::new(Vec::new());
    picture.write_to(&mut bytes, image::ImageFormat::Png)?;
    Ok(write_atomic(path, bytes.get_ref())?)
}

/// `s` with every character but ASCII letters, digits and `_` replaced by `_`: a module name
/// such as `q2|t,p` as a file name (`q2_t_p`).
pub fn safe_stem(s: &str) -> String {
    s.chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || c == '_' {
                c
            } else {
                '_'
            }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn writes_whole_files_and_leaves_no_temporary() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("a.json");
        write_atomic(&path, b"{}").unwrap();
        write_atomic(&path, b"[1]").unwrap();
        assert_eq!(std::fs::read(&path).unwrap(), b"[1]");
        assert!(!tmp_sibling(&path).exists());
        let missing = dir.path().join("no/such/dir/b.json");
        assert!(write_atomic(&missing, b"x").is_err());
    }

    #[test]
    fn png_round_trips() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("p.png");
        let img = image::GrayImage::from_fn(4, 2, |x, y| image::Luma([(x * 10 + y) as u8]));
        write_png(&img, &path).unwrap();
        assert_eq!(image::open(&path).unwrap().to_luma8(), img);
    }
}
