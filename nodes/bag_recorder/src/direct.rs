//! `--direct-io`: the bag written with `O_DIRECT`, past the page cache. A raw-frame recording is
//! hundreds of MiB/s that nobody reads back soon; through the page cache every byte is first
//! copied into freshly allocated cache pages (on some kernels and VMs initialising those pages
//! costs more than the disk), and the cache then evicts what the rest of the robot uses. With
//! `O_DIRECT` the disk reads the bytes straight from this process's buffer.
//!
//! `O_DIRECT` wants the buffer, the file offset and the length aligned to the device's block.
//! The sink keeps what was written since the last flush in one aligned buffer (the MCAP writer
//! seeks back only inside the chunk it is writing, which is after the last flush), and on
//! `flush` writes the whole blocks; the partial last block is written padded and the file
//! truncated to its true length, so a killed recording is a valid prefix as with the page cache.
//! The buffer is allocated once and reused: no fresh pages per chunk.

use std::fs::File;
use std::io::{Seek, SeekFrom, Write};
use std::os::unix::fs::FileExt;
use std::path::Path;

/// The alignment used for buffer, offsets and lengths (the common logical block size of NVMe and
/// SATA disks and of ext4/xfs; a multiple of 512).
pub const BLOCK: usize = 4096;

/// A file written with `O_DIRECT` through an aligned buffer.
#[derive(Debug)]
pub struct DirectWrite {
    file: File,
    /// backing store; the aligned window starts at `align_offset`
    store: Vec<u8>,
    align_offset: usize,
    /// file offset of the window's first byte (a multiple of [`BLOCK`]); bytes before it are on
    /// disk and can no longer be changed
    window_start: u64,
    /// bytes of the window in use (the logical end is `window_start + len`)
    len: usize,
    /// the write position (a seek moves it inside the window)
    position: u64,
}

fn unsupported(what: String) -> std::io::Error {
    std::io::Error::new(std::io::ErrorKind::Unsupported, what)
}

impl DirectWrite {
    /// Create (truncate) `path` for direct writes. A filesystem without `O_DIRECT` (tmpfs before
    /// Linux 6.6, some network filesystems) is an error naming it.
    pub fn create(path: &Path) -> std::io::Result<Self> {
        use std::os::unix::fs::OpenOptionsExt;
        let file = std::fs::OpenOptions::new()
            .write(true)
            .create(true)
            .truncate(true)
            .custom_flags(libc::O_DIRECT)
            .open(path)
            .map_err(|e| {
                if e.raw_os_error() == Some(libc::EINVAL) {
                    std::io::Error::new(
                        e.kind(),
                        format!(
                            "{}: this filesystem does not support O_DIRECT (--direct-io): {e}",
                            path.display()
                        ),
                    )
                } else {
                    e
                }
            })?;
        let mut w = Self { file, store: Vec::new(), align_offset: 0, window_start: 0, len: 0, position: 0 };
        w.reserve(8 << 20);
        Ok(w)
    }

    /// Make room for `total` window bytes (rounded up to whole blocks), keeping the contents.
    fn reserve(&mut self, total: usize) {
        let need = total.div_ceil(BLOCK) * BLOCK;
        if self.store.len() >= self.align_offset + need {
            return;
        }
        // grow by doubling; the new backing store is aligned anew and the window moved into it
        let cap = need.max(2 * (self.store.len().saturating_sub(BLOCK))).max(BLOCK);
        let mut store = vec![0u8; cap + BLOCK];
        let offset = (BLOCK - (store.as_ptr() as usize % BLOCK)) % BLOCK;
        store[offset..offset + self.len]
            .copy_from_slice(&self.store[self.align_offset..self.align_offset + self.len]);
        self.store = store;
        self.align_offset = offset;
    }

    fn window(&self, blocks_bytes: usize) -> &[u8] {
        &self.store[self.align_offset..self.align_offset + blocks_bytes]
    }

    /// Write the window's whole blocks and the padded partial one, truncate the file to its true
    /// length, and keep only the partial block in the window.
    fn write_out(&mut self) -> std::io::Result<()> {
        if self.len == 0 {
            return Ok(());
        }
        let whole = self.len / BLOCK * BLOCK;
        let padded = self.len.div_ceil(BLOCK) * BLOCK;
        // the padding after the true end is zeros (a previous, longer use of the buffer may have
        // left bytes there); the file is cut back to its true length below
        self.store[self.align_offset + self.len..self.align_offset + padded].fill(0);
        self.file.write_all_at(self.window(padded), self.window_start)?;
        let end = self.window_start + self.len as u64;
        self.file.set_len(end)?;
        // keep the partial block: the next write continues it and the block is written again whole
        let tail = self.len - whole;
        if whole > 0 {
            let base = self.align_offset;
            self.store.copy_within(base + whole..base + self.len, base);
            self.window_start += whole as u64;
            self.len = tail;
        }
        Ok(())
    }
}

impl Write for DirectWrite {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        let Some(at) = self.position.checked_sub(self.window_start) else {
            return Err(unsupported(format!(
                "direct-io sink: a write at {} is before its last flush at {}",
                self.position, self.window_start
            )));
        };
        let at = usize::try_from(at).map_err(|_| unsupported("direct-io sink: offset too large".into()))?;
        let end = at + buf.len();
        self.reserve(end);
        self.store[self.align_offset + at..self.align_offset + end].copy_from_slice(buf);
        self.len = self.len.max(end);
        self.position += buf.len() as u64;
        Ok(buf.len())
    }

    fn flush(&mut self) -> std::io::Result<()> {
        self.write_out()
    }
}

impl Seek for DirectWrite {
    fn seek(&mut self, pos: SeekFrom) -> std::io::Result<u64> {
        let end = self.window_start + self.len as u64;
        let target = match pos {
            SeekFrom::Start(p) => Some(p),
            SeekFrom::End(d) => end.checked_add_signed(d),
            SeekFrom::Current(d) => self.position.checked_add_signed(d),
        }
        .ok_or_else(|| std::io::Error::new(std::io::ErrorKind::InvalidInput, "seek before the start"))?;
        if target < self.window_start || target > end {
            return Err(unsupported(format!(
                "direct-io sink: cannot seek to {target}, outside the unflushed {}..={end}",
                self.window_start
            )));
        }
        self.position = target;
        Ok(target)
    }
}

impl Drop for DirectWrite {
    fn drop(&mut self) {
        // what a dropped writer had buffered still reaches the file (a killed recording's tail is
        // lost either way; an error here has nobody to go to)
        let _ = self.write_out();
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    /// The same writes through `DirectWrite` and into a Vec give the same file, with seeks back
    /// inside the unflushed part, flushes mid-block and writes larger than the buffer.
    #[test]
    fn direct_writes_give_the_same_file_as_plain_ones() {
        let dir = tempfile::tempdir_in(concat!(env!("CARGO_MANIFEST_DIR"), "/../../target")).unwrap();
        let path = dir.path().join("d.bin");
        let mut w = match DirectWrite::create(&path) {
            Ok(w) => w,
            Err(e) => {
                // the test's own filesystem may lack O_DIRECT; the error must say so
                assert!(e.to_string().contains("O_DIRECT"), "{e}");
                eprintln!("SKIPPED: {e}");
                return;
            }
        };
        let mut plain = std::io::Cursor::new(Vec::new());
        fn ops(w: &mut dyn WriteSeek) {
            w.write_all(b"MCAP0\r\n").unwrap();
            let header_at = w.stream_position().unwrap();
            w.write_all(&[0u8; 16]).unwrap();
            let big: Vec<u8> = (0..9_000_017u32).map(|i| (i * 31 % 251) as u8).collect();
            w.write_all(&big).unwrap();
            let end = w.stream_position().unwrap();
            w.seek(SeekFrom::Start(header_at)).unwrap();
            w.write_all(&end.to_le_bytes()).unwrap();
            w.seek(SeekFrom::End(0)).unwrap();
            w.flush().unwrap();
            w.write_all(b"after a flush, mid-block").unwrap();
            w.flush().unwrap();
            w.write_all(&[7u8; 5000]).unwrap();
            w.flush().unwrap();
        }
        ops(&mut w);
        ops(&mut plain);
        drop(w);
        let on_disk = std::fs::read(&path).unwrap();
        assert_eq!(on_disk.len(), plain.get_ref().len());
        assert!(on_disk == *plain.get_ref(), "the direct file differs from the plain one");
    }

    #[test]
    fn a_seek_before_the_last_flush_is_an_error_not_a_corruption() {
        let dir = tempfile::tempdir_in(concat!(env!("CARGO_MANIFEST_DIR"), "/../../target")).unwrap();
        let Ok(mut w) = DirectWrite::create(&dir.path().join("e.bin")) else { return };
        w.write_all(&[1u8; 10_000]).unwrap();
        w.flush().unwrap();
        let e = w.seek(SeekFrom::Start(0)).unwrap_err();
        assert_eq!(e.kind(), std::io::ErrorKind::Unsupported);
        // inside the kept partial block is fine
        w.seek(SeekFrom::Start(8192)).unwrap();
    }

    trait WriteSeek: Write + Seek {}
    impl<T: Write + Seek> WriteSeek for T {}
}
