//! The network API: REST handlers, their types and errors, the OpenAPI document and the server.

pub mod error;
pub mod grpc;
pub mod openapi;
pub mod rest;
pub mod server;
pub mod types;
pub mod validate;
