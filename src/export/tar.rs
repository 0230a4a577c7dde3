//! A minimal ustar writer: regular files only, written whole (the size is in the header), and
//! the two zero blocks that end the archive.

pub const BLOCK: usize = 512;

#[derive(Debug, thiserror::Error, PartialEq)]
#[error("tar path too long for ustar: {0}")]
pub struct PathTooLong(pub String);

fn octal(field: &mut [u8], value: u64) {
    // `len - 1` octal digits, zero padded, then NUL.
    let digits = field.len() - 1;
    let text = format!("{value:0digits$o}");
    field[..digits].copy_from_slice(&text.as_bytes()[text.len() - digits..]);
    field[digits] = 0;
}

/// Splits `path` into ustar's `prefix` (≤ 155 bytes) and `name` (≤ 100 bytes) at a `/`.
fn split(path: &str) -> Result<(&str, &str), PathTooLong> {
    if path.len() <= 100 {
        return Ok(("", path));
    }
    path.char_indices()
        .filter(|(_, c)| *c == '/')
        .map(|(i, _)| (&path[..i], &path[i + 1..]))
        .find(|(p, n)| p.len() <= 155 && n.len() <= 100 && !n.is_empty())
        .ok_or_else(|| PathTooLong(path.to_owned()))
}

/// Appends one file (header, data, padding to the block size).
pub fn file(out: &mut Vec<u8>, path: &str, data: &[u8], mtime: u64) -> Result<(), PathTooLong> {
    let (prefix, name) = split(path)?;
    let mut h = [0u8; BLOCK];
    h[..name.len()].copy_from_slice(name.as_bytes());
    octal(&mut h[100..108], 0o644);
    octal(&mut h[108..116], 0);
    octal(&mut h[116..124], 0);
    octal(&mut h[124..136], data.len() as u64);
    octal(&mut h[136..148], mtime);
    h[156] = b'0';
    h[257..263].copy_from_slice(b"ustar\0");
    h[263..265].copy_from_slice(b"00");
    h[345..345 + prefix.len()].copy_from_slice(prefix.as_bytes());
    // The checksum is computed with its own field as spaces.
    h[148..156].fill(b' ');
    let sum: u64 = h.iter().map(|&b| u64::from(b)).sum();
    let text = format!("{sum:06o}\0 ");
    h[148..156].copy_from_slice(text.as_bytes());
    out.extend_from_slice(&h);
    out.extend_from_slice(data);
    out.resize(out.len() + (BLOCK - data.len() % BLOCK) % BLOCK, 0);
    Ok(())
}

/// The end of an archive.
pub fn end(out: &mut Vec<u8>) {
    out.resize(out.len() + 2 * BLOCK, 0);
}

/// Reads an archive written by [`file`] back as `(path, data)` (tests, and `lifemap export`'s
/// check of what it saved).
pub fn read(bytes: &[u8]) -> Option<Vec<(String, Vec<u8>)>> {
    let mut files = Vec::new();
    let mut at = 0;
    while at + BLOCK <= bytes.len() {
        let h = &bytes[at..at + BLOCK];
        if h.iter().all(|&b| b == 0) {
            return Some(files);
        }
        let text = |r: std::ops::Range<usize>| {
            let f = &h[r];
            let end = f.iter().position(|&b| b == 0).unwrap_or(f.len());
            String::from_utf8(f[..end].to_vec()).ok()
        };
        let size = u64::from_str_radix(text(124..135)?.trim(), 8).ok()? as usize;
        let stored: u64 = u64::from_str_radix(text(148..154)?.trim(), 8).ok()?;
        let sum: u64 = h
            .iter()
            .enumerate()
            .map(|(i, &b)| if (148..156).contains(&i) { 32 } else { u64::from(b) })
            .sum();
        if sum != stored {
            return None;
        }
        let (prefix, name) = (text(345..500)?, text(0..100)?);
        let path = if prefix.is_empty() { name } else { format!("{prefix}/{name}") };
        let data = bytes.get(at + BLOCK..at + BLOCK + size)?.to_vec();
        files.push((path, data));
        at += BLOCK + size.div_ceil(BLOCK) * BLOCK;
    }
    None
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn files_read_back_with_checksums() {
        let mut out = Vec::new();
        let long = format!("{}/{}", "d".repeat(120), "f".repeat(90));
        file(&mut out, "a.txt", b"hello", 7).unwrap();
        file(&mut out, &long, &[1u8; 513], 7).unwrap();
        file(&mut out, "empty", b"", 7).unwrap();
        end(&mut out);
        assert_eq!(out.len() % BLOCK, 0);
        let files = read(&out).unwrap();
        assert_eq!(files.len(), 3);
        assert_eq!(files[0], ("a.txt".to_owned(), b"hello".to_vec()));
        assert_eq!(files[1].0, long);
        assert_eq!(files[1].1, vec![1u8; 513]);
        assert!(files[2].1.is_empty());
        assert!(file(&mut Vec::new(), &"x".repeat(300), b"", 0).is_err());
    }
}
