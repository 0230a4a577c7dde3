//! Typed errors: a rank-deficient or malformed problem is reported, never "solved" into garbage.

use thiserror::Error;

/// Why a pose graph could not be built or optimised.
#[derive(Debug, Error, PartialEq)]
pub enum GraphError {
    #[error("factor refers to unknown variable id {0}")]
    UnknownVariable(u64),
    #[error("variable id {0} was added twice")]
    DuplicateVariable(u64),
    #[error("between factor connects variable {0} to itself")]
    SelfLoop(u64),
    #[error("information matrix of factor {factor} is not symmetric positive definite")]
    InvalidInformation { factor: usize },
    #[error("the graph has no variables")]
    Empty,
    #[error("the graph has no prior factor, so its gauge (global pose) is unobservable")]
    NoGauge,
    #[error(
        "the graph is disconnected: {components} components; variable id {example} is not connected to the prior"
    )]
    Disconnected { components: usize, example: u64 },
    #[error("sparse Cholesky failed: the normal equations are not positive definite ({0})")]
    NotPositiveDefinite(String),
    #[error("the initial estimate has {got} poses but the graph has {expected} variables")]
    InitialEstimateSize { expected: usize, got: usize },
    #[error("non-finite cost: the initial estimate or a measurement contains NaN/inf")]
    NonFinite,
    #[error("sparse linear algebra failed: {0}")]
    Linalg(String),
}

/// A malformed g2o file, with the 1-based line it was found on.
#[derive(Debug, Error, PartialEq)]
pub enum G2oError {
    #[error("{path}: cannot read file: {message}")]
    Io { path: String, message: String },
    #[error("line {line}: unsupported record type {tag:?}")]
    UnsupportedTag { line: usize, tag: String },
    #[error("line {line}: {tag} needs {expected} fields, found {found}")]
    FieldCount { line: usize, tag: String, expected: usize, found: usize },
    #[error("line {line}: field {field} ({text:?}) is not a number")]
    BadNumber { line: usize, field: usize, text: String },
    #[error("line {line}: mixes 2-D and 3-D records")]
    MixedDimensions { line: usize },
    #[error("line {line}: quaternion has zero or non-finite norm")]
    BadQuaternion { line: usize },
    #[error("line {line}: vertex {id} defined twice")]
    DuplicateVertex { line: usize, id: u64 },
    #[error("the file contains no vertices and no edges")]
    Empty,
    #[error("line {line}: {source}")]
    Graph { line: usize, source: GraphError },
}

/// Failure of the `graph optimize` command.
#[derive(Debug, Error)]
pub enum CommandError {
    #[error(transparent)]
    G2o(#[from] G2oError),
    #[error(transparent)]
    Graph(#[from] GraphError),
    #[error("{path}: {message}")]
    Io { path: String, message: String },
}
