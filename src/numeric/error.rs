//! Typed errors of the library. Each variant carries the numbers a user needs to fix the
//! input, and its message says what to change. Soft numerical outcomes (rank found, gaps,
//! conditioning) are not errors: they are in [`crate::numeric::ident::IdentReport`].

use thiserror::Error;

/// A model (A, B, C, D) or fault direction that cannot be used.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum ModelError {
    /// A matrix has the wrong shape for the others.
    #[error("matrix {name} is {got_rows}x{got_cols}, expected {want_rows}x{want_cols}")]
    Shape {
        /// Which matrix.
        name: &'static str,
        /// Rows it has.
        got_rows: usize,
        /// Columns it has.
        got_cols: usize,
        /// Rows it needs.
        want_rows: usize,
        /// Columns it needs.
        want_cols: usize,
    },
    /// A matrix given as nested rows has rows of different lengths.
    #[error("matrix {name}: row {row} has {got} entries, row 0 has {want}")]
    Ragged {
        /// Which matrix.
        name: String,
        /// Row index (from 0).
        row: usize,
        /// What was found.
        got: usize,
        /// What was expected.
        want: usize,
    },
    /// A matrix entry is NaN or infinite.
    #[error("matrix {name} has a non-finite entry at ({row}, {col})")]
    NonFinite {
        /// Which matrix.
        name: String,
        /// Row index (from 0).
        row: usize,
        /// Column index (from 0).
        col: usize,
    },
    /// The model has no state, input or output.
    #[error(
        "the model needs at least one state, one input and one output (got n={n}, m={m}, l={l})"
    )]
    Empty {
        /// States.
        n: usize,
        /// Inputs.
        m: usize,
        /// Outputs.
        l: usize,
    },
    /// The nominal model is not Schur stable, so there is no stable fault interval around 0.
    #[error("the nominal model is not stable (spectral radius {spectral_radius:.6} >= 1)")]
    NominalUnstable {
        /// max |λ| of A.
        spectral_radius: f64,
    },
}

/// Identification settings or data that cannot give a model.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum IdentError {
    /// The settings are inconsistent (checked once, before any data).
    #[error("identification settings: {0}")]
    Settings(String),
    /// The window holds fewer samples than the Hankel matrix needs.
    #[error(
        "not enough samples: got {got}, need {need} (T = j + 2i - 1); give more data or lower --block-rows"
    )]
    NotEnoughSamples {
        /// What was found.
        got: usize,
        /// What is needed.
        need: usize,
    },
    /// A sample has the wrong number of inputs or outputs.
    #[error(
        "sample has {got_inputs} inputs and {got_outputs} outputs, expected {want_inputs} and {want_outputs}"
    )]
    Dimension {
        /// Inputs in the sample.
        got_inputs: usize,
        /// Outputs in the sample.
        got_outputs: usize,
        /// Inputs of the plant.
        want_inputs: usize,
        /// Outputs of the plant.
        want_outputs: usize,
    },
    /// A sample holds NaN or infinity.
    #[error("sample {index} holds a non-finite value (NaN or infinity); clean the data")]
    NonFinite {
        /// Index of the sample in the data.
        index: usize,
    },
    /// The input is not persistently exciting: the input rows of H do not have rank 2mi.
    #[error(
        "input is not persistently exciting: rank of the input rows of H is {input_rank}, need 2mi = {need}; \
         use a richer input (random or PRBS) or fewer block rows"
    )]
    NotExciting {
        /// Rank of the input rows of H.
        input_rank: usize,
        /// What is needed.
        need: usize,
    },
    /// The input is exciting on its own, but the outputs dwarf it so much that its
    /// directions in H fall below the rank tolerance (e.g. an unstable plant whose output
    /// grows by orders of magnitude over the window).
    #[error(
        "H has numerical rank {rank} < {need}: the outputs exceed the inputs by a factor {ratio:.1e} \
         over the window (an unstable or badly scaled plant); use a shorter window, \
         --scaling rms, or a smaller --rank-tolerance"
    )]
    DynamicRange {
        /// s₁ of H over s₁ of its input rows.
        ratio: f64,
        /// Numerical rank of H.
        rank: usize,
        /// What is needed.
        need: usize,
    },
    /// The data have rank for a lower order than asked.
    #[error(
        "order {requested} is not supported by the data: H has numerical rank {rank}, which supports at most \
         order {supported}; use --order {supported} or --order auto"
    )]
    OrderTooHigh {
        /// The order asked for.
        requested: usize,
        /// The highest order the rank supports.
        supported: usize,
        /// Numerical rank of H.
        rank: usize,
    },
    /// A dense SVD of the batch path did not converge (faer's iteration limit, at plant
    /// sizes). The one-sided Jacobi SVD of small windows does not fail: it reports its
    /// sweeps and convergence in the identification's report instead.
    #[error(
        "the SVD of {matrix} did not converge; check the data for extreme values or identify this window again"
    )]
    NoConvergence {
        /// Which matrix: `"H"` or `"the intersection"`.
        matrix: &'static str,
    },
    /// The least-squares step for [A B; C D] is singular.
    #[error(
        "least-squares step is singular (condition {condition:e}); the data do not determine the model"
    )]
    Singular {
        /// σmax/σmin of the right-hand factor.
        condition: f64,
    },
}

/// A data file that cannot be read as input/output samples.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum DataError {
    /// No numeric rows.
    #[error("the data hold no numeric rows")]
    Empty,
    /// A token is not a number.
    #[error("line {line}, column {column}: '{token}' is not a number")]
    NotANumber {
        /// Line in the file (from 1).
        line: usize,
        /// Column in the line (from 1).
        column: usize,
        /// The text found.
        token: String,
    },
    /// A value is NaN or infinite.
    #[error("line {line}, column {column}: non-finite value '{token}'")]
    NonFinite {
        /// Line in the file (from 1).
        line: usize,
        /// Column in the line (from 1).
        column: usize,
        /// The text found.
        token: String,
    },
    /// A row has another column count than the first.
    #[error("line {line} has {got} columns, the first data row has {want}")]
    Ragged {
        /// Line in the file (from 1).
        line: usize,
        /// What was found.
        got: usize,
        /// What was expected.
        want: usize,
    },
    /// The file has fewer columns than inputs + outputs.
    #[error(
        "the data have {have} columns, but {inputs} inputs + {outputs} outputs need {need}; check --inputs/--outputs or --columns"
    )]
    TooFewColumns {
        /// Columns in the file.
        have: usize,
        /// What is needed.
        need: usize,
        /// Inputs asked for.
        inputs: usize,
        /// Outputs asked for.
        outputs: usize,
    },
    /// A column selection is malformed or out of range.
    #[error("--columns: {0}")]
    Columns(String),
}
