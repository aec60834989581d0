//! One feature of the dataset as a column of plain numbers, frame after frame.
//!
//! Why a module of its own: the frames fill the columns ([`super::build`]), the sink writes
//! them to Parquet and describes them in `info.json` ([`super::files`]); the type they pass
//! stands below both, so neither reads the other's module to know it.

/// A feature's values, frame after frame (those of the batch not yet written).
#[derive(Debug, Clone, PartialEq)]
pub(crate) enum Values {
    /// `float32` values, `shape.iter().product()` of them per frame.
    F32(Vec<f32>),
    /// `int64` values, one per frame.
    I64(Vec<i64>),
}

/// One feature of the dataset.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Column {
    /// LeRobot's key (e.g. `observation.state`).
    pub name: &'static str,
    /// Shape of one frame's value: `[1]` a scalar, `[n]` a vector, `[rows, n]` a window.
    pub shape: Vec<usize>,
    /// What `info.json` says the elements (or, for a window, the dimensions) are.
    pub names: Option<Vec<String>>,
    /// The values.
    pub values: Values,
}

impl Column {
    pub(crate) fn f32(name: &'static str, shape: Vec<usize>, names: &[&str]) -> Column {
        Column {
            name,
            shape,
            names: Some(names.iter().map(|n| (*n).to_owned()).collect()),
            values: Values::F32(Vec::new()),
        }
    }

    pub(crate) fn i64(name: &'static str) -> Column {
        Column {
            name,
            shape: vec![1],
            names: None,
            values: Values::I64(Vec::new()),
        }
    }

    /// Values per frame.
    pub(crate) fn width(&self) -> usize {
        self.shape.iter().product()
    }

    /// LeRobot's dtype name.
    pub(crate) fn dtype(&self) -> &'static str {
        match self.values {
            Values::F32(_) => "float32",
            Values::I64(_) => "int64",
        }
    }

    pub(crate) fn push_f32(&mut self, v: &[f32]) {
        debug_assert_eq!(v.len(), self.width(), "{}", self.name);
        if let Values::F32(d) = &mut self.values {
            d.extend_from_slice(v);
        }
    }

    pub(crate) fn push_i64(&mut self, v: i64) {
        if let Values::I64(d) = &mut self.values {
            d.push(v);
        }
    }

    /// The column with the values so far, leaving this one empty (its buffer's size kept).
    pub(crate) fn take(&mut self) -> Column {
        let values = match &mut self.values {
            Values::F32(d) => {
                let cap = d.capacity();
                Values::F32(std::mem::replace(d, Vec::with_capacity(cap)))
            }
            Values::I64(d) => {
                let cap = d.capacity();
                Values::I64(std::mem::replace(d, Vec::with_capacity(cap)))
            }
        };
        Column {
            name: self.name,
            shape: self.shape.clone(),
            names: self.names.clone(),
            values,
        }
    }
}
