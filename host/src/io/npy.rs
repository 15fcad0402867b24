//! NumPy `.npy` files (through the `npyz` crate): frames as a 2-D array
//! (frames × channels; a 1-D array is one channel), masks as a 1-D array of
//! booleans or numbers, reconstructions and residuals written as `float64`
//! arrays. Any real or integer dtype of either byte order is read, in C or
//! Fortran order; NaN values are gaps, as in CSV.

use crate::error::{read_file, write_file, Error, Result};
use crate::io::csv::{Frames, Gap};
use npyz::{Deserialize, NpyFile, Order, WriterBuilder};
use std::path::Path;

/// `path` names a `.npy` file.
pub fn is_npy(path: &Path) -> bool {
    path.extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("npy"))
}

/// A `.npy` array read as `f64`: its values in C order and its shape.
struct Array {
    values: Vec<f64>,
    shape: Vec<usize>,
}

fn read_array(path: &Path) -> Result<Array> {
    let bytes = read_file(path)?;
    let bad = |why: String| Error::file(path, format!("not a usable .npy array: {why}"));
    let file = NpyFile::new(&bytes[..]).map_err(|e| bad(e.to_string()))?;
    let shape: Vec<usize> = file
        .shape()
        .iter()
        .map(|&n| usize::try_from(n).map_err(|_| bad(format!("a dimension of {n}"))))
        .collect::<Result<_>>()?;
    let total = shape.iter().try_fold(1usize, |acc, &n| acc.checked_mul(n));
    // The header must not promise more values than the file holds.
    if total.is_none_or(|n| n > bytes.len()) {
        return Err(bad(format!("shape {shape:?} is larger than the file")));
    }
    let order = file.order();
    let dtype = file.dtype().descr();
    let values = as_f64(file).map_err(|e| {
        bad(e.unwrap_or_else(|| {
            format!("dtype {dtype} is not a number type (real, integer or bool)")
        }))
    })?;
    let values = match (order, shape.as_slice()) {
        (Order::Fortran, &[rows, cols]) if rows > 1 && cols > 1 => {
            let mut c = vec![0.0; values.len()];
            for r in 0..rows {
                for k in 0..cols {
                    c[r * cols + k] = values[k * rows + r];
                }
            }
            c
        }
        _ => values,
    };
    Ok(Array { values, shape })
}

/// Values as `f64`, or `None` for a dtype that is not a number and
/// `Some(why)` for data that cannot be read.
type Values = std::result::Result<Vec<f64>, Option<String>>;

/// The values of any number dtype as `f64`.
fn as_f64(file: NpyFile<&[u8]>) -> Values {
    /// The values if the dtype is `T`'s, else the file back.
    fn take<T: Deserialize>(
        file: NpyFile<&[u8]>,
        to_f64: fn(T) -> f64,
    ) -> std::result::Result<Values, NpyFile<&[u8]>> {
        let reader = file.try_data::<T>()?;
        Ok(reader
            .into_iter()
            .map(|v| v.map(to_f64))
            .collect::<std::io::Result<Vec<f64>>>()
            .map_err(|e| Some(e.to_string())))
    }
    macro_rules! first_that_reads {
        ($file:expr, $($t:ty),*) => {{
            let file = $file;
            $(let file = match take::<$t>(file, |v| v as f64) {
                Ok(result) => return result,
                Err(file) => file,
            };)*
            match take::<bool>(file, |v| f64::from(u8::from(v))) {
                Ok(result) => result,
                Err(_) => Err(None),
            }
        }};
    }
    first_that_reads!(file, f64, f32, i64, i32, i16, i8, u64, u32, u16, u8)
}

/// Frames from a `.npy` array: 2-D frames × channels, or 1-D (one
/// channel); `expected` channel counts, when given, are the only ones
/// accepted. NaN values are gaps (see [`Frames::observed`]).
pub fn read_npy_frames(path: &Path, expected: &[usize]) -> Result<Frames> {
    let a = read_array(path)?;
    let (rows, channels) = match a.shape.as_slice() {
        &[rows] => (rows, 1),
        &[rows, channels] => (rows, channels),
        s => {
            return Err(Error::file(
                path,
                format!("an array of shape {s:?}: frames are a 2-D array (frames × channels)"),
            ))
        }
    };
    if !expected.is_empty() && !expected.contains(&channels) {
        let alternatives: Vec<String> = expected.iter().map(|n| n.to_string()).collect();
        return Err(Error::file(
            path,
            format!(
                "{channels} channels (shape {:?}), expected {}",
                a.shape,
                alternatives.join(" or ")
            ),
        ));
    }
    if rows == 0 || channels == 0 {
        return Err(Error::file(
            path,
            format!("no frames (shape {:?})", a.shape),
        ));
    }
    let mut gaps = Vec::new();
    for (t, row) in a.values.chunks_exact(channels).enumerate() {
        if let Some(c) = row.iter().position(|v| v.is_nan()) {
            gaps.push(Gap {
                frame: t,
                line: t + 1,
                column: c + 1,
            });
        }
        if let Some(c) = row.iter().position(|v| v.is_infinite()) {
            return Err(Error::file(
                path,
                format!("row {}, column {}: not a finite number", t + 1, c + 1),
            ));
        }
    }
    Ok(Frames {
        channels,
        values: a.values,
        names: None,
        gaps,
    })
}

/// A mask from a `.npy` array of one value a frame: `0`/`false` missing,
/// `1`/`true` observed.
pub fn read_npy_mask(path: &Path) -> Result<Vec<bool>> {
    let a = read_array(path)?;
    if !matches!(a.shape.as_slice(), &[_] | &[_, 1]) {
        return Err(Error::file(
            path,
            format!(
                "an array of shape {:?}: a mask is one value a frame",
                a.shape
            ),
        ));
    }
    a.values
        .iter()
        .enumerate()
        .map(|(t, &v)| match v {
            0.0 => Ok(false),
            1.0 => Ok(true),
            _ => Err(Error::file(
                path,
                format!("row {}: {v}, expected 0 (missing) or 1 (observed)", t + 1),
            )),
        })
        .collect()
}

/// Frames (`channels` values each) as a `float64` array of shape
/// frames × channels; rows `keep` marks missing are NaN.
pub fn npy_bytes(frames: &[f64], channels: usize, keep: Option<&[bool]>) -> Result<Vec<u8>> {
    let channels = channels.max(1);
    let rows = frames.len() / channels;
    let mut out = Vec::new();
    let written = (|| {
        let mut writer = npyz::WriteOptions::<f64>::new()
            .default_dtype()
            .shape(&[rows as u64, channels as u64])
            .writer(&mut out)
            .begin_nd()?;
        for (t, row) in frames.chunks_exact(channels).enumerate() {
            let kept = keep.is_none_or(|k| k.get(t).copied().unwrap_or(true));
            for &v in row {
                writer.push(&if kept { v } else { f64::NAN })?;
            }
        }
        writer.finish()
    })();
    written.map_err(|e| Error::new(format!("cannot encode a .npy array: {e}")))?;
    Ok(out)
}

/// Writes frames to `path` as [`npy_bytes`].
pub fn write_npy_frames(
    path: &Path,
    frames: &[f64],
    channels: usize,
    keep: Option<&[bool]>,
) -> Result<()> {
    write_file(path, &npy_bytes(frames, channels, keep)?)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn frames_round_trip_with_gaps() {
        let dir = std::env::temp_dir().join(format!("stprim-npy-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("f.npy");
        let values = [1.0, 2.0, 3.0, 4.0, 5.0, 6.0];
        write_npy_frames(&path, &values, 2, Some(&[true, false, true])).unwrap();
        let f = read_npy_frames(&path, &[2]).unwrap();
        assert_eq!(f.channels, 2);
        assert_eq!(
            f.gaps,
            [Gap {
                frame: 1,
                line: 2,
                column: 1
            }]
        );
        assert_eq!((f.values[0], f.values[5]), (1.0, 6.0));
        assert!(read_npy_frames(&path, &[3])
            .unwrap_err()
            .to_string()
            .contains("2 channels"));
        std::fs::write(&path, b"\x93NUMPY garbage").unwrap();
        let e = read_npy_frames(&path, &[]).unwrap_err().to_string();
        assert!(
            e.contains("f.npy") && e.contains("not a usable .npy"),
            "{e}"
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
