//! The MotionGlot service: one task front-end with two codecs around it (REST with its OpenAPI
//! document, gRPC with live robot streaming), their wire types, errors and the server.

pub mod auth;
pub mod error;
pub mod frontend;
pub mod grpc;
pub mod listener;
pub mod openapi;
pub mod rest;
pub mod server;
pub mod web;
