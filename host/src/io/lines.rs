//! Frames that arrive as text lines, one frame a line (from a pipe, a FIFO,
//! a serial port): numbers separated by commas, spaces or tabs, an optional
//! header of channel names on the first line. A line that is not a frame
//! (garbage, the wrong number of values, NaN, a partial line at a
//! disconnect) is not an error here: it comes out as [`Line::Bad`] with its
//! number and reason, and a live encoder skips it as a missing frame.

use crate::error::quoted;
use std::io::BufRead;
use std::time::Instant;

/// One line of a live stream, as read.
#[derive(Debug, Clone, PartialEq)]
pub enum Line {
    /// A frame of as many values as the stream takes.
    Frame(Vec<f64>),
    /// The first line, when it is not all numbers: channel names.
    Header(Vec<String>),
    /// Not a frame: why.
    Bad(String),
}

/// A line with its number (1-based) and the moment it arrived.
#[derive(Debug, Clone, PartialEq)]
pub struct Arrival {
    /// Line number, from 1.
    pub number: usize,
    /// When the line's last byte was read.
    pub at: Instant,
    /// The line exactly as it arrived (without its end of line).
    pub text: String,
    /// What it is.
    pub line: Line,
}

/// Splits a line into its fields: commas, spaces and tabs all separate.
fn fields(text: &str) -> Vec<&str> {
    text.split(|c: char| c == ',' || c.is_whitespace())
        .filter(|f| !f.is_empty())
        .collect()
}

/// Parses one line: `accepted` are the frame widths the stream takes (any
/// if empty); `first` whether it is the stream's first line (the only one
/// that may be a header).
pub fn parse_line(text: &str, accepted: &[usize], first: bool) -> Option<Line> {
    let parts = fields(text);
    if parts.is_empty() {
        return None;
    }
    let numbers: Vec<Option<f64>> = parts.iter().map(|f| f.parse::<f64>().ok()).collect();
    if first && numbers.iter().all(Option::is_none) {
        return Some(Line::Header(parts.iter().map(|s| s.to_string()).collect()));
    }
    if let Some(k) = numbers.iter().position(Option::is_none) {
        return Some(Line::Bad(format!(
            "value {}: {} is not a number",
            k + 1,
            quoted(parts[k])
        )));
    }
    let values: Vec<f64> = numbers.into_iter().flatten().collect();
    if !accepted.is_empty() && !accepted.contains(&values.len()) {
        let expected: Vec<String> = accepted.iter().map(|n| n.to_string()).collect();
        return Some(Line::Bad(format!(
            "{} values, expected {}",
            values.len(),
            expected.join(" or ")
        )));
    }
    if let Some(k) = values.iter().position(|v| !v.is_finite()) {
        return Some(Line::Bad(format!("value {}: not a finite number", k + 1)));
    }
    Some(Line::Frame(values))
}

/// Lines of a live stream as they arrive: each read is timed, blank lines
/// are passed over, a last line without its end of line (a disconnect) is
/// [`Line::Bad`]. Ends at the end of input; a read error ends it too,
/// and is kept in [`Lines::error`].
pub struct Lines<R> {
    reader: R,
    accepted: Vec<usize>,
    number: usize,
    first: bool,
    buf: Vec<u8>,
    /// The read error that ended the stream, if one did.
    pub error: Option<std::io::Error>,
}

impl<R: BufRead> Lines<R> {
    /// Lines of `reader`; frames must have one of the `accepted` widths
    /// (any if empty).
    pub fn new(reader: R, accepted: &[usize]) -> Self {
        Lines {
            reader,
            accepted: accepted.to_vec(),
            number: 0,
            first: true,
            buf: Vec::new(),
            error: None,
        }
    }
}

impl<R: BufRead> Iterator for Lines<R> {
    type Item = Arrival;

    fn next(&mut self) -> Option<Arrival> {
        loop {
            self.buf.clear();
            match self.reader.read_until(b'\n', &mut self.buf) {
                Ok(0) => return None,
                Ok(_) => {}
                Err(e) if e.kind() == std::io::ErrorKind::Interrupted => continue,
                Err(e) => {
                    self.error = Some(e);
                    return None;
                }
            }
            let at = Instant::now();
            self.number += 1;
            let complete = self.buf.last() == Some(&b'\n');
            let text = String::from_utf8_lossy(&self.buf)
                .trim_end_matches(['\n', '\r'])
                .to_string();
            let line = if !complete {
                Some(Line::Bad(
                    "a partial line (the input ended inside it)".into(),
                ))
            } else if std::str::from_utf8(&self.buf).is_err() {
                Some(Line::Bad("not text (bytes that are not UTF-8)".into()))
            } else {
                parse_line(&text, &self.accepted, self.first)
            };
            let Some(line) = line else {
                continue;
            };
            self.first = false;
            return Some(Arrival {
                number: self.number,
                at,
                text,
                line,
            });
        }
    }
}
