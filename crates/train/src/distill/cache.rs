//! A run's teacher maps on disk. Running the teacher on thousands of photos takes
//! longer than many runs' first epochs, and a resumed run needs the same maps: the run
//! keeps them in its directory and reads them back when nothing they depend on changed.
//!
//! The file: a magic, the key (a text naming the teacher, TTA, the input size and every
//! photo's path, size and CRC-32), the photos in order, each a frame with
//! its maps or the reason it could not be read, and a CRC-32 of all that. A file whose
//! key differs, or that is short or damaged, is not used: the maps are computed again.

use super::{SoftMaps, teacher_crc};
use crate::data::Frame;
use milsd_core::format::Representation;
use milsd_core::format::crc32;
use milsd_data::labels::Skipped;
use std::io::{self, Read, Write};
use std::path::{Path, PathBuf};

/// The file's name in a run directory.
pub const FILE: &str = "teacher-maps.bin";

/// Change it whenever a frame's conversion or the maps' sums change: stored maps of
/// another build are then not read.
const MAGIC: &[u8; 8] = b"MILSDTM1";

/// What the maps depend on: the teacher's bytes, TTA, the frames' side and each photo's
/// path and bytes. A photo is named by its contents, not its modification time, so that
/// a copy of the same photos at the same path (a fresh checkout of the data, `cp`
/// without `-p`) keeps the maps.
pub fn key(teacher: &[u8], tta: bool, input: usize, photos: &[PathBuf]) -> String {
    let mut key =
        format!("teacher {:08x} {}\ntta {tta}\ninput {input}\n", teacher_crc(teacher), teacher.len());
    for p in photos {
        let stamp = std::fs::read(p).ok().map(|b| format!("{} {:08x}", b.len(), crc32(&b)));
        key.push_str(&format!("{}\t{}\n", p.display(), stamp.as_deref().unwrap_or("-")));
    }
    key
}

/// Write `photos` (a frame with its maps, or why the photo was skipped) under `key`, to
/// a temporary file renamed over `path` once complete (and removed if writing fails).
pub fn save(path: &Path, key: &str, photos: &[Result<Frame, Skipped>]) -> io::Result<()> {
    if let Some(dir) = path.parent() {
        std::fs::create_dir_all(dir)?;
    }
    let tmp = path.with_extension("bin.tmp");
    let written = write(&tmp, key, photos).and_then(|_| std::fs::rename(&tmp, path));
    if written.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    written
}

fn write(tmp: &Path, key: &str, photos: &[Result<Frame, Skipped>]) -> io::Result<()> {
    let mut w = Crc { inner: io::BufWriter::new(std::fs::File::create(tmp)?), hasher: Default::default() };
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
    file.sync_all()
}

/// The photos stored in `path` under `key`; `None` if there is no such file, its key
/// differs, or it is short or damaged. Read record by record (the file is about the
/// size of the maps it holds), its CRC checked at the end.
pub fn load(path: &Path, key: &str) -> Option<Vec<Result<Frame, Skipped>>> {
    let file = std::fs::File::open(path).ok()?;
    let len = file.metadata().ok()?.len();
    let mut r =
        Reader { inner: io::BufReader::new(file), hasher: Default::default(), left: len.checked_sub(4)? };
    if r.take(MAGIC.len())? != MAGIC || r.bytes()? != key.as_bytes() {
        return None;
    }
    let count = r.u64()?;
    let mut photos = Vec::new();
    for _ in 0..count {
        photos.push(match r.take(1)?[0] {
            0 => Ok(read_frame(&mut r)?),
            1 => {
                let text = |b: Vec<u8>| String::from_utf8(b).ok();
                Err(Skipped { path: text(r.bytes()?)?, reason: text(r.bytes()?)? })
            }
            _ => return None,
        });
    }
    let crc = r.hasher.clone().finalize();
    let mut stored = [0u8; 4];
    r.inner.read_exact(&mut stored).ok()?;
    (r.left == 0 && u32::from_le_bytes(stored) == crc).then_some(photos)
}

fn read_frame(r: &mut Reader) -> Option<Frame> {
    let representation = Representation::from_code(r.take(1)?[0])?;
    let pixels = r.bytes()?;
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

/// Reads the file's fields, hashing them, and never more than the `left` bytes before
/// the CRC (a damaged length asks for no more memory than the file holds).
struct Reader {
    inner: io::BufReader<std::fs::File>,
    hasher: crc32fast::Hasher,
    left: u64,
}

impl Reader {
    fn take(&mut self, n: usize) -> Option<Vec<u8>> {
        self.left = self.left.checked_sub(n as u64)?;
        let mut buf = vec![0u8; n];
        self.inner.read_exact(&mut buf).ok()?;
        self.hasher.update(&buf);
        Some(buf)
    }
    fn u64(&mut self) -> Option<u64> {
        Some(u64::from_le_bytes(self.take(8)?.try_into().ok()?))
    }
    fn bytes(&mut self) -> Option<Vec<u8>> {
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
    use std::time::{Duration, UNIX_EPOCH};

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

    fn photo(pixels: Vec<u8>, soft: SoftMaps) -> Result<Frame, Skipped> {
        Ok(Frame { pixels, lines: vec![], doubtful: vec![], soft: Some(soft) })
    }

    fn skipped(path: &Path) -> Result<Frame, Skipped> {
        Err(Skipped { path: path.display().to_string(), reason: "not an image".into() })
    }

    #[test]
    fn stored_maps_read_back_only_under_their_key_and_intact() {
        let bytes = shipped();
        let mut t = Teacher::new(&bytes, &NetConfig::paper(1, ReprName::V6), true).unwrap();
        let stored = vec![photo(frame(), t.maps(&frame()).unwrap()), skipped(Path::new("a/b.jpg"))];
        let dir = scratch("round-trip");
        let path = dir.join("run").join(FILE);
        save(&path, "key", &stored).unwrap();
        assert!(!path.with_extension("bin.tmp").exists());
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
        // Well written (its CRC right) but inconsistent: maps that do not fill the grid,
        // more maps than a head has.
        let soft = t.maps(&frame()).unwrap();
        for odd in [
            SoftMaps { side: 127, ..soft.clone() },
            SoftMaps { maps: 9, sums: vec![0; 128 * 128 * 9], ..soft },
        ] {
            save(&path, "key", &[photo(frame(), odd)]).unwrap();
            assert!(load(&path, "key").is_none());
        }
        std::fs::remove_dir_all(dir).unwrap();
    }

    #[test]
    fn the_key_names_the_teacher_tta_input_and_each_photo() {
        let dir = scratch("key");
        let (a, b) = (dir.join("a.png"), dir.join("b.png"));
        std::fs::write(&a, b"a").unwrap();
        let (w1, long) = (
            shipped(),
            std::fs::read(concat!(env!("CARGO_MANIFEST_DIR"), "/../../models/milsd-w1-v6-long.milsd"))
                .unwrap(),
        );
        let key1 = key(&w1, true, 256, std::slice::from_ref(&a));
        assert_eq!(key1, key(&w1, true, 256, std::slice::from_ref(&a)));
        assert_ne!(key1, key(&long, true, 256, std::slice::from_ref(&a)));
        assert_ne!(key1, key(&w1, false, 256, std::slice::from_ref(&a)));
        assert_ne!(key1, key(&w1, true, 128, std::slice::from_ref(&a)));
        assert_ne!(key1, key(&w1, true, 256, &[a.clone(), b.clone()]));
        std::fs::write(&a, b"ab").unwrap();
        assert_ne!(key1, key(&w1, true, 256, std::slice::from_ref(&a)), "a photo of another size");
        std::fs::write(&a, b"b").unwrap();
        assert_ne!(key1, key(&w1, true, 256, std::slice::from_ref(&a)), "other bytes of the same size");
        std::fs::write(&a, b"a").unwrap();
        let later = UNIX_EPOCH + Duration::from_secs(2_000_000_000);
        std::fs::File::options().write(true).open(&a).unwrap().set_modified(later).unwrap();
        assert_eq!(key1, key(&w1, true, 256, std::slice::from_ref(&a)), "the same bytes written again");
        std::fs::remove_dir_all(dir).unwrap();
    }

    /// `teacher_frames` reads the maps its cache holds for the same teacher, TTA, input
    /// and photos, tries the photos skipped then again, and computes every map again
    /// (and stores them) when a photo changed.
    #[test]
    fn teacher_frames_read_their_cache_until_a_photo_changes() {
        let dir = scratch("teacher-frames");
        let photos = [dir.join("bars.png"), dir.join("reversed.png")];
        let reversed: Vec<u8> = frame().into_iter().rev().collect();
        let save_photo = |path: &Path, f: &[u8], at: u64| {
            image::GrayImage::from_raw(256, 256, f.to_vec()).unwrap().save(path).unwrap();
            let t = UNIX_EPOCH + Duration::from_secs(at);
            std::fs::File::options().write(true).open(path).unwrap().set_modified(t).unwrap();
        };
        save_photo(&photos[0], &frame(), 1_000_000);
        save_photo(&photos[1], &reversed, 1_000_000);
        let (bytes, net, cache) = (shipped(), NetConfig::paper(1, ReprName::V6), dir.join(FILE));
        let run = |skipped: &mut Vec<Skipped>, from_cache: bool| {
            let (frames, read) = teacher_frames(&bytes, &net, true, &photos, Some(&cache), skipped).unwrap();
            assert_eq!(read, from_cache);
            frames
        };
        let computed = run(&mut vec![], false);
        assert_eq!(computed.len(), 2);
        let key = key(&bytes, true, 256, &photos);
        let computed: Vec<_> = computed.into_iter().map(Ok).collect();
        assert_eq!(parts(&load(&cache, &key).unwrap()), parts(&computed));
        // What is stored under the same key is what a second call returns, but for the
        // photo skipped then, which loads now (and is stored).
        let mut one = Teacher::new(&bytes, &net, false).unwrap();
        save(&cache, &key, &[photo(frame(), one.maps(&frame()).unwrap()), skipped(&photos[1])]).unwrap();
        let mut skips = vec![];
        let read = run(&mut skips, true);
        assert!(skips.is_empty(), "{skips:?}");
        assert_eq!(read[0].soft, one.maps(&frame()).ok(), "one view's maps, as stored");
        assert_eq!(read[1].soft, computed[1].as_ref().unwrap().soft, "the retried photo, with TTA");
        assert!(load(&cache, &key).unwrap()[1].is_ok());
        // The same photo written again later (a fresh copy of the data): still read back.
        save_photo(&photos[0], &frame(), 3_000_000);
        run(&mut vec![], true);
        // A changed photo: all maps are computed again.
        save_photo(&photos[0], &reversed, 2_000_000);
        let again = run(&mut vec![], false);
        assert_eq!(again[0].pixels, reversed);
        assert_eq!(again[0].soft, computed[1].as_ref().unwrap().soft);
        std::fs::remove_dir_all(dir).unwrap();
    }
}
