//! A small DBC parser and signal codec, enough for `fixtures/acc8r.dbc` and
//! DBC files like it.
//!
//! Parsed: `VERSION`, `BU_` (node names), `BO_` (messages) and `SG_` (signals:
//! name, optional multiplexer indicator, start bit, length, byte order `@1`
//! little-endian (Intel) or `@0` big-endian (Motorola), `+`/`-` signedness,
//! `(factor,offset)`, `[min|max]`, unit, receivers). Every other statement
//! (`CM_`, `VAL_`, `BA_DEF_`, `BA_`, `VAL_TABLE_`, `SIG_VALTYPE_`, …) is
//! skipped up to its closing `;`, across lines and over `;` inside strings;
//! `NS_` and its indented list and `BS_` are skipped too. Errors name the line
//! and column. Not supported: float signals (`SIG_VALTYPE_` is skipped, so
//! they decode as integers), value tables, attributes, extended multiplexing.
//! Vector's pseudo-message `VECTOR__INDEPENDENT_SIG_MSG` is dropped with its
//! signals.
//!
//! # Bit numbering
//!
//! Start bits, byte orders and the Motorola "sawtooth" are those of the one
//! bit codec, [`crate::bits`], which the CAN layout uses too; a [`Signal`]
//! hands out its [`BitField`] with [`Signal::field`].
//!
//! ```
//! use acc8r_proto::dbc::Dbc;
//!
//! let dbc = Dbc::parse(
//!     "BO_ 256 DEMO: 8 NODE\n SG_ speed : 7|16@0+ (0.5,-10) [-10|32757.5] \"km/h\" HOST\n",
//! ).unwrap();
//! let speed = dbc.message("DEMO").unwrap().signal("speed").unwrap();
//! assert_eq!(speed.decode_raw(&[0x12, 0x34, 0, 0, 0, 0, 0, 0]), Some(0x1234));
//! assert_eq!(speed.decode_physical(&[0x12, 0x34, 0, 0, 0, 0, 0, 0]), Some(0x1234 as f64 * 0.5 - 10.0));
//! ```

use crate::bits::BitField;
pub use crate::bits::ByteOrder;

/// A parse error, with its 1-based line and column.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("DBC line {line}, column {column}: {message}")]
pub struct DbcError {
    /// 1-based line.
    pub line: usize,
    /// 1-based column (characters).
    pub column: usize,
    /// What was expected or what is wrong.
    pub message: String,
}

/// Why a signal could not be decoded or encoded.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SignalError {
    /// The data is shorter than the signal reaches.
    #[error("signal `{signal}` needs {needed} data bytes, the frame has {len}")]
    DataTooShort {
        /// Signal name.
        signal: String,
        /// Bytes the signal needs.
        needed: usize,
        /// Bytes given.
        len: usize,
    },
    /// A raw value outside what the signal's bits hold.
    #[error("signal `{signal}`: raw value {raw} is outside {min}..={max} ({bits} bits)")]
    OutOfRange {
        /// Signal name.
        signal: String,
        /// The raw value asked for.
        raw: i128,
        /// Smallest raw value.
        min: i128,
        /// Largest raw value.
        max: i128,
        /// Signal length.
        bits: u16,
    },
    /// A physical value that maps to no raw value (NaN, infinite, zero factor).
    #[error("signal `{signal}`: physical value {value} has no raw value (factor {factor})")]
    NotRepresentable {
        /// Signal name.
        signal: String,
        /// The value asked for.
        value: f64,
        /// The signal's factor.
        factor: f64,
    },
    /// The message has no signal of that name.
    #[error("message `{message}` has no signal `{signal}`")]
    NoSuchSignal {
        /// Message name.
        message: String,
        /// Signal name asked for.
        signal: String,
    },
}

/// One `SG_` line.
#[derive(Debug, Clone, PartialEq)]
pub struct Signal {
    /// Name.
    pub name: String,
    /// Multiplexer indicator as written (`M`, `m3`), if any; not interpreted.
    pub multiplex: Option<String>,
    /// Start bit (see the [module docs](self) for the numbering).
    pub start_bit: u16,
    /// Length in bits, 1..=64.
    pub length: u16,
    /// Byte order.
    pub byte_order: ByteOrder,
    /// Two's complement signed (`-`) or unsigned (`+`).
    pub signed: bool,
    /// physical = raw × factor + offset.
    pub factor: f64,
    /// physical = raw × factor + offset.
    pub offset: f64,
    /// Minimum physical value as declared (not enforced).
    pub min: f64,
    /// Maximum physical value as declared (not enforced).
    pub max: f64,
    /// Unit.
    pub unit: String,
    /// Receiving nodes.
    pub receivers: Vec<String>,
    /// 1-based line of the `SG_` in the DBC text.
    pub line: usize,
}

impl Signal {
    /// The signal's place in the data, from the one bit codec ([`crate::bits`]).
    pub fn field(&self) -> BitField {
        BitField::new(self.start_bit, self.length, self.byte_order, self.signed)
    }

    /// Data bytes the signal needs: the frame must be at least this long.
    pub fn bytes_needed(&self) -> usize {
        self.field().bytes_needed()
    }

    /// The signal's bits as an unsigned number; `None` if `data` is too short.
    pub fn raw_bits(&self, data: &[u8]) -> Option<u64> {
        self.field().extract(data)
    }

    /// Interprets `bits` (as from [`raw_bits`](Self::raw_bits)) with the
    /// signal's signedness.
    pub fn raw_from_bits(&self, bits: u64) -> i128 {
        self.field().value_i128(bits)
    }

    /// The raw integer value; `None` if `data` is too short.
    pub fn decode_raw(&self, data: &[u8]) -> Option<i128> {
        let field = self.field();
        field.extract(data).map(|b| field.value_i128(b))
    }

    /// raw × factor + offset.
    pub fn to_physical(&self, raw: i128) -> f64 {
        raw as f64 * self.factor + self.offset
    }

    /// The physical value; `None` if `data` is too short.
    pub fn decode_physical(&self, data: &[u8]) -> Option<f64> {
        self.decode_raw(data).map(|r| self.to_physical(r))
    }

    /// Smallest and largest raw value the signal's bits hold.
    pub fn raw_range(&self) -> (i128, i128) {
        self.field().raw_range()
    }

    /// Writes the raw value into `data`, leaving every other bit as it was.
    pub fn encode_raw(&self, data: &mut [u8], raw: i128) -> Result<(), SignalError> {
        let field = self.field();
        if !field.holds(raw) {
            let (min, max) = field.raw_range();
            return Err(SignalError::OutOfRange {
                signal: self.name.clone(),
                raw,
                min,
                max,
                bits: self.length,
            });
        }
        field
            .insert(data, raw as u64)
            .map_err(|needed| SignalError::DataTooShort {
                signal: self.name.clone(),
                needed,
                len: data.len(),
            })
    }

    /// The raw value nearest to a physical value: `round((value − offset) / factor)`.
    pub fn raw_for_physical(&self, value: f64) -> Result<i128, SignalError> {
        let raw = ((value - self.offset) / self.factor).round();
        let (min, max) = self.raw_range();
        if !raw.is_finite() {
            return Err(SignalError::NotRepresentable {
                signal: self.name.clone(),
                value,
                factor: self.factor,
            });
        }
        if raw < min as f64 || raw > max as f64 {
            let clamped = if raw < 0.0 { i128::MIN } else { i128::MAX };
            return Err(SignalError::OutOfRange {
                signal: self.name.clone(),
                raw: clamped,
                min,
                max,
                bits: self.length,
            });
        }
        Ok(raw as i128)
    }

    /// Writes the raw value nearest to a physical value.
    pub fn encode_physical(&self, data: &mut [u8], value: f64) -> Result<(), SignalError> {
        let raw = self.raw_for_physical(value)?;
        self.encode_raw(data, raw)
    }
}

/// One decoded signal of a message.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SignalValue<'a> {
    /// Signal name.
    pub name: &'a str,
    /// Raw integer value.
    pub raw: i128,
    /// raw × factor + offset.
    pub physical: f64,
    /// Unit.
    pub unit: &'a str,
}

/// One `BO_` block.
#[derive(Debug, Clone, PartialEq)]
pub struct Message {
    /// Identifier without the DBC's extended flag (bit 31).
    pub id: u32,
    /// 29-bit identifier (bit 31 was set in the DBC).
    pub extended: bool,
    /// Name.
    pub name: String,
    /// Length in bytes (the DLC, for classic CAN).
    pub dlc: u8,
    /// Sending node.
    pub transmitter: String,
    /// Its signals, in file order.
    pub signals: Vec<Signal>,
    /// 1-based line of the `BO_`.
    pub line: usize,
}

impl Message {
    /// The signal of that name.
    pub fn signal(&self, name: &str) -> Option<&Signal> {
        self.signals.iter().find(|s| s.name == name)
    }

    /// Decodes every signal of the message from `data`, raw and physical.
    pub fn decode<'a>(&'a self, data: &[u8]) -> Result<Vec<SignalValue<'a>>, SignalError> {
        self.signals
            .iter()
            .map(|s| match s.decode_raw(data) {
                Some(raw) => Ok(SignalValue {
                    name: &s.name,
                    raw,
                    physical: s.to_physical(raw),
                    unit: &s.unit,
                }),
                None => Err(SignalError::DataTooShort {
                    signal: s.name.clone(),
                    needed: s.bytes_needed(),
                    len: data.len(),
                }),
            })
            .collect()
    }

    /// Encodes physical values by signal name into a zeroed payload of `dlc`
    /// bytes; signals not named stay raw 0.
    pub fn encode(&self, values: &[(&str, f64)]) -> Result<Vec<u8>, SignalError> {
        let mut data = vec![0u8; usize::from(self.dlc)];
        for &(name, value) in values {
            let s = self.signal(name).ok_or_else(|| SignalError::NoSuchSignal {
                message: self.name.clone(),
                signal: name.to_string(),
            })?;
            s.encode_physical(&mut data, value)?;
        }
        Ok(data)
    }
}

/// A parsed DBC file.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Dbc {
    /// The `VERSION` string.
    pub version: String,
    /// The `BU_` nodes.
    pub nodes: Vec<String>,
    /// The messages, in file order.
    pub messages: Vec<Message>,
}

impl Dbc {
    /// The message of that name.
    pub fn message(&self, name: &str) -> Option<&Message> {
        self.messages.iter().find(|m| m.name == name)
    }

    /// The message with that identifier.
    pub fn message_by_id(&self, id: u32, extended: bool) -> Option<&Message> {
        self.messages
            .iter()
            .find(|m| m.id == id && m.extended == extended)
    }

    /// Parses DBC text.
    pub fn parse(text: &str) -> Result<Dbc, DbcError> {
        Parser::default().run(text)
    }
}

/// A cursor over one line.
struct Cursor<'a> {
    line: usize,
    text: &'a str,
    pos: usize,
}

impl<'a> Cursor<'a> {
    fn new(line: usize, text: &'a str) -> Self {
        Self { line, text, pos: 0 }
    }

    fn column(&self) -> usize {
        self.text[..self.pos].chars().count() + 1
    }

    fn error(&self, message: impl Into<String>) -> DbcError {
        DbcError {
            line: self.line,
            column: self.column(),
            message: message.into(),
        }
    }

    fn rest(&self) -> &'a str {
        &self.text[self.pos..]
    }

    fn skip_ws(&mut self) {
        let rest = self.rest();
        self.pos += rest.len() - rest.trim_start().len();
    }

    fn peek(&mut self) -> Option<char> {
        self.skip_ws();
        self.rest().chars().next()
    }

    fn found(&mut self) -> String {
        match self.peek() {
            None => "the end of the line".to_string(),
            Some(c) => {
                let word: String = self
                    .rest()
                    .chars()
                    .take_while(|c| !c.is_whitespace())
                    .take(20)
                    .collect();
                if word.is_empty() {
                    format!("`{c}`")
                } else {
                    format!("`{word}`")
                }
            }
        }
    }

    fn expect(&mut self, c: char, what: &str) -> Result<(), DbcError> {
        if self.peek() == Some(c) {
            self.pos += c.len_utf8();
            Ok(())
        } else {
            let found = self.found();
            Err(self.error(format!("expected `{c}` {what}, found {found}")))
        }
    }

    fn eat(&mut self, c: char) -> bool {
        if self.peek() == Some(c) {
            self.pos += c.len_utf8();
            true
        } else {
            false
        }
    }

    fn take_while(&mut self, f: impl Fn(char) -> bool) -> &'a str {
        let rest = self.rest();
        let n = rest
            .char_indices()
            .find(|&(_, c)| !f(c))
            .map_or(rest.len(), |(i, _)| i);
        self.pos += n;
        &rest[..n]
    }

    fn ident(&mut self, what: &str) -> Result<&'a str, DbcError> {
        self.skip_ws();
        let starts_ok = self
            .rest()
            .chars()
            .next()
            .is_some_and(|c| c.is_ascii_alphabetic() || c == '_');
        if !starts_ok {
            let found = self.found();
            return Err(self.error(format!("expected {what} (a name), found {found}")));
        }
        Ok(self.take_while(|c| c.is_ascii_alphanumeric() || c == '_'))
    }

    fn uint(&mut self, what: &str) -> Result<u64, DbcError> {
        self.skip_ws();
        let start = self.pos;
        let digits = self.take_while(|c| c.is_ascii_digit());
        digits.parse::<u64>().map_err(|_| {
            self.pos = start;
            let found = self.found();
            self.error(format!(
                "expected {what} (an unsigned integer), found {found}"
            ))
        })
    }

    fn number(&mut self, what: &str) -> Result<f64, DbcError> {
        self.skip_ws();
        let start = self.pos;
        let text =
            self.take_while(|c| c.is_ascii_digit() || matches!(c, '+' | '-' | '.' | 'e' | 'E'));
        match text.parse::<f64>() {
            Ok(v) if v.is_finite() => Ok(v),
            _ => {
                self.pos = start;
                let found = self.found();
                Err(self.error(format!("expected {what} (a number), found {found}")))
            }
        }
    }

    fn string(&mut self, what: &str) -> Result<String, DbcError> {
        self.expect('"', &format!("to open {what}"))?;
        let mut out = String::new();
        let mut chars = self.rest().char_indices();
        while let Some((i, c)) = chars.next() {
            match c {
                '"' => {
                    self.pos += i + 1;
                    return Ok(out);
                }
                '\\' => {
                    if let Some((_, e)) = chars.next() {
                        out.push(e);
                    }
                }
                _ => out.push(c),
            }
        }
        self.pos = self.text.len();
        Err(self.error(format!("{what} has no closing `\"`")))
    }

    fn end(&mut self, what: &str) -> Result<(), DbcError> {
        match self.peek() {
            None => Ok(()),
            Some(_) => {
                let found = self.found();
                Err(self.error(format!("unexpected {found} after {what}")))
            }
        }
    }
}

/// What `SG_` lines attach to.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Current {
    None,
    Message(usize),
    /// A pseudo-message whose signals are dropped.
    Discard,
}

#[derive(Debug, Default)]
struct Parser {
    dbc: Dbc,
}

/// Statements without a closing `;`.
const LINE_STATEMENTS: [&str; 6] = ["VERSION", "NS_", "BS_", "BU_", "BO_", "SG_"];

impl Parser {
    fn run(mut self, text: &str) -> Result<Dbc, DbcError> {
        let lines: Vec<&str> = text.lines().collect();
        let mut current = Current::None;
        let mut in_ns = false;
        let mut i = 0;
        while i < lines.len() {
            let line_no = i + 1;
            let line = lines[i].strip_prefix('\u{FEFF}').unwrap_or(lines[i]);
            let trimmed = line.trim();
            i += 1;
            if trimmed.is_empty() {
                in_ns = false;
                continue;
            }
            let indented = line.starts_with(char::is_whitespace);
            let mut cur = Cursor::new(line_no, line);
            cur.skip_ws();
            let keyword = cur.take_while(|c| c.is_ascii_alphanumeric() || c == '_');
            if in_ns && indented && keyword.len() == trimmed.len() {
                continue; // an entry of the NS_ list
            }
            in_ns = false;
            if keyword.is_empty() {
                let found = cur.found();
                return Err(cur.error(format!(
                    "expected a DBC keyword (BO_, SG_, CM_, …), found {found}"
                )));
            }
            if !LINE_STATEMENTS.contains(&keyword) {
                current = Current::None;
                i = skip_statement(&lines, line_no, cur.pos, keyword)?;
                continue;
            }
            match keyword {
                "VERSION" => {
                    self.dbc.version = cur.string("the version string")?;
                    cur.end("the version string")?;
                }
                "NS_" => in_ns = true,
                "BS_" => {}
                "BU_" => {
                    cur.expect(':', "after BU_")?;
                    while cur.peek().is_some() {
                        let n = cur.ident("a node name")?;
                        self.dbc.nodes.push(n.to_string());
                    }
                }
                "BO_" => current = self.message(&mut cur)?,
                _ => match current {
                    // "SG_"
                    Current::Message(m) => {
                        let dlc = self.dbc.messages[m].dlc;
                        let (signal, name_column) = parse_signal(&mut cur, dlc)?;
                        let msg = &mut self.dbc.messages[m];
                        if let Some(other) = msg.signal(&signal.name) {
                            return Err(DbcError {
                                line: line_no,
                                column: name_column,
                                message: format!(
                                    "signal `{}` appears twice in message `{}` (first on line {})",
                                    signal.name, msg.name, other.line
                                ),
                            });
                        }
                        msg.signals.push(signal);
                    }
                    Current::Discard => {}
                    Current::None => {
                        return Err(DbcError {
                            line: line_no,
                            column: 1 + line.len() - line.trim_start().len(),
                            message: "SG_ outside a BO_ block: a signal must follow its message"
                                .to_string(),
                        })
                    }
                },
            }
        }
        Ok(self.dbc)
    }

    fn message(&mut self, cur: &mut Cursor<'_>) -> Result<Current, DbcError> {
        let id_col = {
            cur.skip_ws();
            cur.column()
        };
        let raw = cur.uint("the message identifier")?;
        let raw = u32::try_from(raw).map_err(|_| DbcError {
            line: cur.line,
            column: id_col,
            message: format!("message identifier {raw} does not fit 32 bits"),
        })?;
        let name = cur.ident("the message name")?.to_string();
        cur.expect(':', "after the message name")?;
        let dlc_col = {
            cur.skip_ws();
            cur.column()
        };
        let dlc = cur.uint("the message length in bytes")?;
        let transmitter = if cur.peek().is_some() {
            cur.ident("the transmitting node")?.to_string()
        } else {
            String::new()
        };
        cur.end("the transmitting node")?;
        let at = |column: usize, message: String| DbcError {
            line: cur.line,
            column,
            message,
        };
        let extended = raw & 0x8000_0000 != 0;
        if extended && raw & 0x6000_0000 != 0 {
            return Ok(Current::Discard); // VECTOR__INDEPENDENT_SIG_MSG and the like
        }
        let id = raw & 0x1FFF_FFFF;
        if !extended && id > 0x7FF {
            return Err(at(id_col, format!("identifier {id:#X} of `{name}` exceeds 11 bits (a 29-bit one has bit 31 set, {:#X})", id | 0x8000_0000)));
        }
        let dlc = u8::try_from(dlc).ok().filter(|&d| d <= 64).ok_or_else(|| {
            at(
                dlc_col,
                format!("message `{name}` is {dlc} bytes long; at most 64"),
            )
        })?;
        if let Some(other) = self.dbc.message_by_id(id, extended) {
            return Err(at(
                id_col,
                format!(
                    "identifier {id:#X} of `{name}` is already used by `{}` (line {})",
                    other.name, other.line
                ),
            ));
        }
        if let Some(other) = self.dbc.message(&name) {
            return Err(at(
                id_col,
                format!(
                    "message name `{name}` is already used on line {}",
                    other.line
                ),
            ));
        }
        self.dbc.messages.push(Message {
            id,
            extended,
            name,
            dlc,
            transmitter,
            signals: Vec::new(),
            line: cur.line,
        });
        Ok(Current::Message(self.dbc.messages.len() - 1))
    }
}

/// Parses the rest of an `SG_` line (after the keyword); returns the signal
/// and the column of its name.
fn parse_signal(cur: &mut Cursor<'_>, dlc: u8) -> Result<(Signal, usize), DbcError> {
    cur.skip_ws();
    let name_column = cur.column();
    let name = cur.ident("the signal name")?.to_string();
    let multiplex = if cur.peek() == Some(':') {
        None
    } else {
        Some(cur.ident("a multiplexer indicator or `:`")?.to_string())
    };
    cur.expect(':', "after the signal name")?;
    cur.skip_ws();
    let start_col = cur.column();
    let start = cur.uint("the start bit")?;
    cur.expect('|', "between start bit and length")?;
    cur.skip_ws();
    let len_col = cur.column();
    let length = cur.uint("the signal length")?;
    cur.expect('@', "before the byte order")?;
    let byte_order = match cur.peek() {
        Some('1') => ByteOrder::LittleEndian,
        Some('0') => ByteOrder::BigEndian,
        _ => {
            let found = cur.found();
            return Err(cur.error(format!("expected byte order `1` (little-endian) or `0` (big-endian) after `@`, found {found}")));
        }
    };
    cur.pos += 1;
    let signed = match cur.peek() {
        Some('+') => false,
        Some('-') => true,
        _ => {
            let found = cur.found();
            return Err(cur.error(format!(
                "expected `+` (unsigned) or `-` (signed), found {found}"
            )));
        }
    };
    cur.pos += 1;
    cur.expect('(', "before factor and offset")?;
    let factor = cur.number("the factor")?;
    cur.expect(',', "between factor and offset")?;
    let offset = cur.number("the offset")?;
    cur.expect(')', "after the offset")?;
    cur.expect('[', "before minimum and maximum")?;
    let min = cur.number("the minimum")?;
    cur.expect('|', "between minimum and maximum")?;
    let max = cur.number("the maximum")?;
    cur.expect(']', "after the maximum")?;
    let unit = cur.string("the unit")?;
    let mut receivers = Vec::new();
    while cur.peek().is_some() {
        receivers.push(cur.ident("a receiving node")?.to_string());
        cur.eat(',');
    }
    let bad = |column: usize, message: String| DbcError {
        line: cur.line,
        column,
        message,
    };
    let length = u16::try_from(length)
        .ok()
        .filter(|l| (1..=64).contains(l))
        .ok_or_else(|| {
            bad(
                len_col,
                format!("signal `{name}` is {length} bits long; it must be 1 to 64"),
            )
        })?;
    let start_bit = u16::try_from(start)
        .ok()
        .filter(|&s| s < 512)
        .ok_or_else(|| {
            bad(
                start_col,
                format!("start bit {start} of `{name}` is beyond any CAN frame"),
            )
        })?;
    let signal = Signal {
        name,
        multiplex,
        start_bit,
        length,
        byte_order,
        signed,
        factor,
        offset,
        min,
        max,
        unit,
        receivers,
        line: cur.line,
    };
    let needed = signal.bytes_needed();
    if needed > usize::from(dlc) {
        return Err(bad(
            start_col,
            format!(
                "signal `{}` ({}|{}{}) reaches byte {}, beyond the message's {dlc} bytes",
                signal.name,
                start_bit,
                length,
                signal.byte_order,
                needed - 1
            ),
        ));
    }
    if signal.factor == 0.0 {
        return Err(bad(
            start_col,
            format!("signal `{}` has factor 0", signal.name),
        ));
    }
    Ok((signal, name_column))
}

/// Skips a `;`-terminated statement that starts at line `line_no` (1-based)
/// at byte `from`, possibly spanning lines, ignoring `;` inside strings.
/// Returns the index of the line after it.
fn skip_statement(
    lines: &[&str],
    line_no: usize,
    from: usize,
    keyword: &str,
) -> Result<usize, DbcError> {
    let mut in_string = false;
    let mut escaped = false;
    for (k, line) in lines.iter().enumerate().skip(line_no - 1) {
        let start = if k == line_no - 1 { from } else { 0 };
        for c in line.get(start..).unwrap_or("").chars() {
            if in_string {
                match (escaped, c) {
                    (true, _) => escaped = false,
                    (false, '\\') => escaped = true,
                    (false, '"') => in_string = false,
                    _ => {}
                }
            } else if c == '"' {
                in_string = true;
            } else if c == ';' {
                return Ok(k + 1);
            }
        }
    }
    Err(DbcError {
        line: line_no,
        column: 1,
        message: format!(
            "`{keyword}` statement has no closing `;`{}",
            if in_string {
                " (a string is not closed)"
            } else {
                ""
            }
        ),
    })
}

#[allow(clippy::unwrap_used)]
#[cfg(test)]
mod tests {
    use super::*;

    const ACC8R: &str = include_str!("../../fixtures/acc8r.dbc");

    fn one_signal(sg: &str) -> Signal {
        let text = format!("BO_ 1 M: 8 X\n SG_ {sg} \"\" X\n");
        match Dbc::parse(&text) {
            Ok(dbc) => dbc.messages[0].signals[0].clone(),
            Err(e) => panic!("{sg}: {e}"),
        }
    }

    #[test]
    fn parses_the_acc8r_dbc() {
        let dbc = Dbc::parse(ACC8R).unwrap();
        assert_eq!(dbc.version, "ACC8-R 1.0");
        assert_eq!(dbc.nodes, ["ACC8R", "HOST", "DRIVE"]);
        let names: Vec<_> = dbc
            .messages
            .iter()
            .map(|m| (m.name.as_str(), m.id, m.dlc, m.signals.len()))
            .collect();
        assert_eq!(
            names,
            [
                ("ACC_A", 0x120, 8, 7),
                ("ACC_B", 0x121, 8, 7),
                ("ACC_C", 0x122, 8, 9),
                ("TIME", 0x123, 8, 2),
                ("STATUS", 0x12F, 8, 5),
                ("MOTOR_CMD", 0x140, 8, 3),
                ("MOTOR_FB", 0x141, 8, 6),
            ]
        );
        let hip = dbc
            .message("MOTOR_FB")
            .unwrap()
            .signal("hip_angle")
            .unwrap();
        assert_eq!(
            (hip.start_bit, hip.length, hip.byte_order, hip.signed),
            (0, 32, ByteOrder::LittleEndian, true)
        );
        assert_eq!(
            (hip.factor, hip.offset, hip.min, hip.max),
            (1e-6, 0.0, -2147.483648, 2147.483647)
        );
        assert_eq!(
            (hip.unit.as_str(), hip.receivers.as_slice()),
            ("rad", &["HOST".to_string()][..])
        );
        assert_eq!(
            dbc.message_by_id(0x123, false).map(|m| m.name.as_str()),
            Some("TIME")
        );
        assert!(dbc.message_by_id(0x123, true).is_none());
    }

    /// An ACC_A frame worked by hand from ICD section 4: seq 5, ch1 0x1234,
    /// ch2 −1, ch3 −32768, flags bit0 and bit2.
    #[test]
    fn decodes_a_hand_worked_acc_a_frame() {
        let dbc = Dbc::parse(ACC8R).unwrap();
        let m = dbc.message("ACC_A").unwrap();
        let data = [0x05, 0x34, 0x12, 0xFF, 0xFF, 0x00, 0x80, 0b0000_0101];
        let values: Vec<(&str, i128)> = m
            .decode(&data)
            .unwrap()
            .iter()
            .map(|v| (v.name, v.raw))
            .collect();
        assert_eq!(
            values,
            [
                ("seq", 5),
                ("ch1", 0x1234),
                ("ch2", -1),
                ("ch3", -32768),
                ("ovr_ch1", 1),
                ("ovr_ch2", 0),
                ("ovr_ch3", 1)
            ]
        );
        // Physical values: MOTOR_FB hip angle −1 500 000 µrad = −1.5 rad, velocity 250 mrad/s.
        let fb = dbc.message("MOTOR_FB").unwrap();
        let a = (-1_500_000i32).to_le_bytes();
        let data = [a[0], a[1], a[2], a[3], 0xFA, 0x00, 0b011, 9];
        let v = fb.decode(&data).unwrap();
        assert!((v[0].physical + 1.5).abs() < 1e-12 && v[0].unit == "rad");
        assert!((v[1].physical - 0.25).abs() < 1e-12);
        assert_eq!(
            v.iter().map(|v| v.raw).collect::<Vec<_>>(),
            [-1_500_000, 250, 1, 1, 0, 9]
        );
        assert_eq!(
            fb.encode(&[
                ("hip_angle", -1.5),
                ("hip_velocity", 0.25),
                ("enabled", 1.0),
                ("fault", 1.0),
                ("counter", 9.0)
            ])
            .unwrap(),
            data
        );
        assert!(matches!(
            fb.decode(&data[..7]),
            Err(SignalError::DataTooShort {
                needed: 8,
                len: 7,
                ..
            })
        ));
    }

    /// Motorola (big-endian) signals worked by hand with the DBC sawtooth:
    /// MSB at the start bit, down through the byte, on at bit 7 of the next.
    #[test]
    fn motorola_hand_worked() {
        let data = [0xAB, 0xCD, 0x00, 0x00, 0, 0, 0, 0];
        // 7|16@0+: byte0 is the high byte: 0xABCD.
        assert_eq!(
            one_signal("s : 7|16@0+ (1,0) [0|0]").decode_raw(&data),
            Some(0xABCD)
        );
        // 3|12@0+: byte0 bits 3..0 (0xB) then all of byte1 (0xCD): 0xBCD.
        assert_eq!(
            one_signal("s : 3|12@0+ (1,0) [0|0]").decode_raw(&data),
            Some(0xBCD)
        );
        // 5|10@0-: byte0 bits 5..0 = 101011, byte1 bits 7..4 = 1100 →
        // 10 1011 1100 = 0x2BC = 700; the top bit is set, so 700 − 1024 = −324.
        let s = one_signal("s : 5|10@0- (1,0) [0|0]");
        assert_eq!(s.raw_bits(&data), Some(0x2BC));
        assert_eq!(s.decode_raw(&data), Some(-324));
        // 11|20@0+ over three bytes: byte1 bits 3..0, byte2, byte3.
        let s = one_signal("s : 11|20@0+ (1,0) [0|0]");
        assert_eq!(s.decode_raw(&[0x00, 0xFA, 0xBC, 0xDE]), Some(0xABCDE));
        assert_eq!(s.bytes_needed(), 4);
        // A one-bit Motorola signal is just that bit.
        assert_eq!(
            one_signal("s : 6|1@0+ (1,0) [0|1]").decode_raw(&[0b0100_0000]),
            Some(1)
        );
        // Little-endian across bytes for contrast: 4|12@1+ over AB CD: 0xCDAB >> 4 = 0xCDA.
        assert_eq!(
            one_signal("s : 4|12@1+ (1,0) [0|0]").decode_raw(&data),
            Some(0xCDA)
        );
    }

    #[test]
    fn encode_touches_only_its_bits() {
        let s = one_signal("s : 3|12@0+ (1,0) [0|0]");
        let mut data = [0xFF; 8];
        s.encode_raw(&mut data, 0x123).unwrap();
        assert_eq!(data, [0xF1, 0x23, 0xFF, 0xFF, 0xFF, 0xFF, 0xFF, 0xFF]);
        let s = one_signal("s : 5|10@0- (1,0) [0|0]");
        let mut data = [0u8; 2];
        s.encode_raw(&mut data, -324).unwrap();
        assert_eq!(data, [0x2B, 0xC0]);
        let s = one_signal("s : 4|12@1- (0.5,-10) [0|0]");
        let mut data = [0xFF; 3];
        s.encode_physical(&mut data, -10.5).unwrap(); // raw −1 = 0xFFF
        assert_eq!(data, [0xFF, 0xFF, 0xFF]);
        s.encode_physical(&mut data, -10.0).unwrap(); // raw 0
        assert_eq!(data, [0x0F, 0x00, 0xFF]); // bits 4..=15: the high nibble of byte0 and all of byte1
        assert!(matches!(
            s.encode_raw(&mut data, 2048),
            Err(SignalError::OutOfRange {
                min: -2048,
                max: 2047,
                ..
            })
        ));
        assert!(matches!(
            s.encode_physical(&mut data, f64::NAN),
            Err(SignalError::NotRepresentable { .. })
        ));
        // 64-bit signals at both ends of their range.
        let s = one_signal("s : 0|64@1+ (1,0) [0|0]");
        let mut data = [0u8; 8];
        s.encode_raw(&mut data, u64::MAX as i128).unwrap();
        assert_eq!(data, [0xFF; 8]);
        assert_eq!(s.decode_raw(&data), Some(u64::MAX as i128));
        let s = one_signal("s : 7|64@0- (1,0) [0|0]");
        assert_eq!(s.decode_raw(&data), Some(-1));
    }

    #[test]
    fn round_trips_every_geometry() {
        for order in ["0", "1"] {
            for sign in ["+", "-"] {
                for len in 1..=64u16 {
                    for start in 0..64u16 {
                        let sg = format!("s : {start}|{len}@{order}{sign} (1,0) [0|0]");
                        let text = format!("BO_ 1 M: 8 X\n SG_ {sg} \"\" X\n");
                        let Ok(dbc) = Dbc::parse(&text) else { continue }; // does not fit 8 bytes
                        let s = &dbc.messages[0].signals[0];
                        let (min, max) = s.raw_range();
                        for raw in [min, max, (min + max) / 2, min + 1] {
                            let mut data = [0x5Au8; 8];
                            s.encode_raw(&mut data, raw).unwrap();
                            assert_eq!(s.decode_raw(&data), Some(raw), "{sg} raw {raw}");
                            // The other bits are untouched.
                            let mut other = data;
                            s.encode_raw(&mut other, 0).unwrap();
                            let mut zero = [0x5Au8; 8];
                            s.encode_raw(&mut zero, 0).unwrap();
                            assert_eq!(other, zero, "{sg}");
                        }
                    }
                }
            }
        }
    }

    #[test]
    fn skips_comments_values_and_attributes() {
        let text = "VERSION \"\"\n\nNS_ :\n\tNS_DESC_\n\tCM_\n\tBA_DEF_\n\nBS_:\n\nBU_: A B\n\
                    BO_ 2147484000 EXT: 4 A\n SG_ m M : 0|8@1+ (1,0) [0|0] \"\" B\n SG_ x m1 : 8|8@1+ (1,0) [0|0] \"\" B, A\n\
                    BO_ 3221225472 VECTOR__INDEPENDENT_SIG_MSG: 0 Vector__XXX\n SG_ lost : 0|8@1+ (1,0) [0|0] \"\" Vector__XXX\n\
                    CM_ \"multi-line; with \\\"quotes\\\"\nand ; semicolons\";\n\
                    CM_ SG_ 2147484000 x \"comment\";\n\
                    BA_DEF_ BO_ \"GenMsgCycleTime\" INT 0 65535;\nBA_ \"GenMsgCycleTime\" BO_ 2147484000 100;\n\
                    VAL_ 2147484000 m 0 \"zero\" 1 \"one\" ;\nSIG_VALTYPE_ 2147484000 x : 1;\n";
        let dbc = Dbc::parse(text).unwrap();
        assert_eq!(dbc.messages.len(), 1);
        let m = &dbc.messages[0];
        assert_eq!((m.id, m.extended), (0x160, true));
        assert_eq!(m.signals[0].multiplex.as_deref(), Some("M"));
        assert_eq!(m.signals[1].multiplex.as_deref(), Some("m1"));
        assert_eq!(m.signals[1].receivers, ["B", "A"]);
        // CRLF line endings too.
        let crlf = ACC8R.replace('\n', "\r\n");
        assert_eq!(Dbc::parse(&crlf).unwrap(), Dbc::parse(ACC8R).unwrap());
    }

    #[test]
    fn errors_name_line_and_column() {
        let err = |text: &str| Dbc::parse(text).unwrap_err();
        let e = err("BO_ 1 M: 8 X\n SG_ a : 0|8@2+ (1,0) [0|1] \"\" X\n");
        assert_eq!((e.line, e.column), (2, 14), "{e}");
        assert!(
            e.to_string()
                .starts_with("DBC line 2, column 14: expected byte order"),
            "{e}"
        );
        let e = err("BO_ 1 M: 8 X\n SG_ a : 0 8@1+ (1,0) [0|1] \"\" X\n");
        assert_eq!((e.line, e.column), (2, 12), "{e}");
        let e = err("BO_ 1 M: 8 X\n SG_ a : 60|8@1+ (1,0) [0|1] \"\" X\n");
        assert_eq!((e.line, e.column), (2, 10), "{e}");
        assert!(e.message.contains("beyond the message's 8 bytes"), "{e}");
        let e = err("\n SG_ a : 0|8@1+ (1,0) [0|1] \"\" X\n");
        assert_eq!((e.line, e.column), (2, 2), "{e}");
        let e = err("BO_ 1 M: 8 X\nBO_ 1 N: 8 X\n");
        assert_eq!((e.line, e.column), (2, 5), "{e}");
        let e = err("BO_ 4096 M: 8 X\n");
        assert!(e.message.contains("exceeds 11 bits"), "{e}");
        let e = err("BO_ 1 M: 8 X\n SG_ a : 0|8@1+ (x,0) [0|1] \"\" X\n");
        assert_eq!((e.line, e.column), (2, 18), "{e}");
        let e = err("BO_ 1 M: 8 X\n SG_ a : 0|8@1+ (1,0) [0|1] \"unit X\n");
        assert!(e.message.contains("closing"), "{e}");
        let e = err("BO_ 1 M: 8 X\nCM_ \"never closed;\n");
        assert_eq!((e.line, e.column), (2, 1), "{e}");
        let e = err("BO_ 1 M: 8 X\n SG_ a : 0|8@1+ (1,0) [0|1] \"\" X\n SG_ a : 8|8@1+ (1,0) [0|1] \"\" X\n");
        assert_eq!((e.line, e.column), (3, 6), "{e}");
        let e = err("BO_ 1 M: 8 X\n SG_ a : 0|0@1+ (1,0) [0|1] \"\" X\n");
        assert_eq!((e.line, e.column), (2, 12), "{e}");
        let e = err("BO_ 1 M: 8 X\n@@\n");
        assert_eq!((e.line, e.column), (2, 1), "{e}");
    }
}
