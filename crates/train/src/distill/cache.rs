//! A run's teacher maps on disk. Running the teacher on thousands of photos takes
//! longer than many runs' first epochs, and a resumed run needs the same maps: the run
//! keeps them in its directory and reads them back when nothing they depend on changed.
//!
//! The file: a magic, the key (a text naming the teacher, TTA, the input size and every
//! photo's path, size and modification time), the photos in order, each a frame with
//! its maps or the reason it could not be read, and a CRC-32 of all that. A file whose
//! key differs, or that is short or damaged, is not used: the maps are computed again.

use super::{SoftMaps, teacher_crc};
use crate::data::Frame;
use milsd_core::format::{Representation, crc32};
use milsd_data::labels::Skipped;
use std::io::{self, Write};
use std::path::{Path, PathBuf};
use std::time::UNIX_EPOCH;

/// The file's name in a run directory.
pub const FILE: &str = "teacher-maps.bin";

const MAGIC: &[u8; 8] = b"MILSDTM1";

/// What the maps depend on: the teacher's bytes, TTA, the frames' side and each photo.
pub fn key(teacher: &[u8], tta: bool, input: usize, photos: &[PathBuf]) -> String {
    let mut key =
        format!("teacher {:08x} {}\ntta {tta}\ninput {input}\n", teacher_crc(teacher), teacher.len());
    for p in photos {
        let stamp = std::fs::metadata(p).ok().map(|m| {
            let nanos = m.modified().ok().and_then(|t| t.duration_since(UNIX_EPOCH).ok());
            format!("{} {}", m.len(), nanos.map_or(0, |d| d.as_nanos()))
        });
        key.push_str(&format!("{}\t{}\n", p.display(), stamp.as_deref().unwrap_or("-")));
    }
    key
}

/// Write `photos` (a frame with its maps, or why the photo was skipped) under `key`, to
/// a temporary file renamed over `path` once complete.
pub fn save(path: &Path, key: &str, photos: &[Result<Frame, Skipped>]) -> io::Result<()> {
    if let Some(dir) = path.parent() {
        std::fs::create_dir_all(dir)?;
    }
    let tmp = path.with_extension("bin.tmp");
    let mut w = Crc { inner: io::BufWriter::new(std::fs::File::create(&tmp)?), hasher: Default::default() };
    w.write_all(MAGIC)?;
    write_bytes(&mut w, key.as_bytes())?;
    w.write_all(&(photos.len() as u64).to_le_bytes())?;
    for photo in photos {
        match photo {
            Ok(f) => {
                let soft = f.soft.as_ref().ok_or_else(|| io::Error::other("a photo without maps"))?;
                w.write_all(&[0, soft.representation.code()])?;
                write_bytes(&mut w, &f.pixels)?;
                w.write_all(&(soft.side as u64).to_le_bytes())?;
                w.write_all(&(soft.maps as u64).to_le_bytes())?;
                for s in soft.scale {
                    w.write_all(&s.to_le_bytes())?;
                }
                let sums: Vec<u8> = soft.sums.iter().flat_map(|v| v.to_le_bytes()).collect();
                write_bytes(&mut w, &sums)?;
            }
            Err(s) => {
                w.write_all(&[1])?;
                write_bytes(&mut w, s.path.as_bytes())?;
                write_bytes(&mut w, s.reason.as_bytes())?;
            }
        }
    }
    let crc = w.hasher.clone().finalize();
    let mut file = w.inner.into_inner().map_err(|e| e.into_error())?;
    file.write_all(&crc.to_le_bytes())?;
    file.sync_all()?;
    std::fs::rename(&tmp, path)
}

/// The photos stored in `path` under `key`; `None` if there is no such file, its key
/// differs, or it is short or damaged.
pub fn load(path: &Path, key: &str) -> Option<Vec<Result<Frame, Skipped>>> {
    let bytes = std::fs::read(path).ok()?;
    let (body, crc) = bytes.split_at_checked(bytes.len().checked_sub(4)?)?;
    if crc32(body).to_le_bytes() != crc {
        return None;
    }
    let mut r = Reader(body.strip_prefix(MAGIC)?);
    if r.bytes()? != key.as_bytes() {
        return None;
    }
    let count = usize::try_from(r.u64()?).ok()?;
    let mut photos = Vec::with_capacity(count.min(1 << 20));
    for _ in 0..count {
        photos.push(match r.take(1)?[0] {
            0 => Ok(read_frame(&mut r)?),
            1 => {
                let text = |b: &[u8]| String::from_utf8(b.to_vec()).ok();
                Err(Skipped { path: text(r.bytes()?)?, reason: text(r.bytes()?)? })
            }
            _ => return None,
        });
    }
    r.0.is_empty().then_some(photos)
}

fn read_frame(r: &mut Reader<'_>) -> Option<Frame> {
    let representation = Representation::from_code(r.take(1)?[0])?;
    let pixels = r.bytes()?.to_vec();
    let side = usize::try_from(r.u64()?).ok()?;
    let maps = usize::try_from(r.u64()?).ok()?;
    let mut scale = [0f32; 8];
    for s in &mut scale {
        *s = f32::from_le_bytes(r.take(4)?.try_into().ok()?);
    }
    let sums: Vec<i16> = r.bytes()?.chunks_exact(2).map(|b| i16::from_le_bytes([b[0], b[1]])).collect();
    if maps > scale.len() || side.checked_mul(side)?.checked_mul(maps)? != sums.len() {
        return None;
    }
    let soft = SoftMaps { sums, side, maps, scale, representation };
    Some(Frame { pixels, lines: Vec::new(), doubtful: Vec::new(), soft: Some(soft) })
}

fn write_bytes(w: &mut impl Write, b: &[u8]) -> io::Result<()> {
    w.write_all(&(b.len() as u64).to_le_bytes())?;
    w.write_all(b)
}

/// A writer that hashes what it writes.
struct Crc<W> {
    inner: W,
    hasher: crc32fast::Hasher,
}

impl<W: Write> Write for Crc<W> {
    fn write(&mut self, buf: &[u8]) -> io::Result<usize> {
        let n = self.inner.write(buf)?;
        self.hasher.update(&buf[..n]);
        Ok(n)
    }
    fn flush(&mut self) -> io::Result<()> {
        self.inner.flush()
    }
}

/// Reads the file's fields from the front of a slice.
struct Reader<'a>(&'a [u8]);

impl<'a> Reader<'a> {
    fn take(&mut self, n: usize) -> Option<&'a [u8]> {
        let (head, rest) = self.0.split_at_checked(n)?;
        self.0 = rest;
        Some(head)
    }
    fn u64(&mut self) -> Option<u64> {
        Some(u64::from_le_bytes(self.take(8)?.try_into().ok()?))
    }
    fn bytes(&mut self) -> Option<&'a [u8]> {
        let n = usize::try_from(self.u64()?).ok()?;
        self.take(n)
    }
}

#[cfg(test)]
mod tests {
    use super::super::tests::{frame, shipped};
    use super::super::{Teacher, teacher_frames};
    use super::*;
    use crate::model::{NetConfig, ReprName};

    fn scratch(name: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("milsd-maps-{}-{name}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        d
    }

    /// A frame and its maps, reduced to what can be compared.
    fn parts(photos: &[Result<Frame, Skipped>]) -> Vec<Result<(Vec<u8>, SoftMaps), Skipped>> {
        photos.iter().map(|p| p.clone().map(|f| (f.pixels, f.soft.unwrap()))).collect()
    }

    fn photos(t: &mut Teacher<'_>) -> Vec<Result<Frame, Skipped>> {
        let pixels = frame();
        let soft = Some(t.maps(&pixels).unwrap());
        let skipped = Skipped { path: "a/b.jpg".into(), reason: "not an image".into() };
        vec![Ok(Frame { pixels, lines: vec![], doubtful: vec![], soft }), Err(skipped)]
    }

    #[test]
    fn stored_maps_read_back_only_under_their_key_and_intact() {
        let bytes = shipped();
        let mut t = Teacher::new(&bytes, &NetConfig::paper(1, ReprName::V6), true).unwrap();
        let stored = photos(&mut t);
        let path = scratch("round-trip").join("run").join(FILE);
        save(&path, "key", &stored).unwrap();
        assert_eq!(parts(&load(&path, "key").unwrap()), parts(&stored));
        assert!(load(&path, "another key").is_none());
        let good = std::fs::read(&path).unwrap();
        for at in [0, 20, good.len() / 2, good.len() - 1] {
            let mut bad = good.clone();
            bad[at] ^= 0x10;
            std::fs::write(&path, &bad).unwrap();
            assert!(load(&path, "key").is_none(), "byte {at} changed");
        }
        for len in [0, 3, 40, good.len() - 1] {
            std::fs::write(&path, &good[..len]).unwrap();
            assert!(load(&path, "key").is_none(), "{len} bytes");
        }
    }

    /// `teacher_frames` reads the maps its cache holds for the same teacher, TTA, input
    /// and photos, and computes them again (and stores them) when a photo changed.
    #[test]
    fn teacher_frames_read_their_cache_until_a_photo_changes() {
        let dir = scratch("teacher-frames");
        let photo = dir.join("bars.png");
        let save_photo =
            |f: &[u8]| image::GrayImage::from_raw(256, 256, f.to_vec()).unwrap().save(&photo).unwrap();
        save_photo(&frame());
        let (bytes, net, cache) = (shipped(), NetConfig::paper(1, ReprName::V6), dir.join(FILE));
        let run = |skipped: &mut Vec<Skipped>, from_cache: bool| {
            let (frames, read) =
                teacher_frames(&bytes, &net, true, std::slice::from_ref(&photo), Some(&cache), skipped)
                    .unwrap();
            assert_eq!(read, from_cache);
            frames
        };
        let computed = run(&mut vec![], false);
        assert_eq!(computed.len(), 1);
        let key = key(&bytes, true, 256, std::slice::from_ref(&photo));
        assert_eq!(parts(&load(&cache, &key).unwrap()), parts(&[Ok(computed[0].clone())]));
        // Maps stored under the same key are what a second call returns.
        let mut t = Teacher::new(&bytes, &net, false).unwrap();
        save(&cache, &key, &photos(&mut t)).unwrap();
        let mut skipped = vec![];
        let read = run(&mut skipped, true);
        assert_eq!(skipped.len(), 1, "the stored skip is reported");
        assert_ne!(read[0].soft, computed[0].soft, "one view's maps, as stored");
        assert_eq!(read[0].soft, t.maps(&frame()).ok());
        // A changed photo is seen again.
        let mut other = frame();
        other.reverse();
        save_photo(&other);
        let again = run(&mut vec![], false);
        assert_eq!(again[0].pixels, other);
        let mut four = Teacher::new(&bytes, &net, true).unwrap();
        assert_eq!(again[0].soft, four.maps(&other).ok());
    }
}
