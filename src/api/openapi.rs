//! The OpenAPI 3.1 document served at `/api/v1/openapi.json`. Its paths are generated from
//! the handlers' `#[utoipa::path]` attributes as the router registers them
//! ([`super::router`]), its schemas from the types of [`crate::protocol`]; this file holds
//! what no handler says: the title, the bearer scheme, and the error answers the handlers
//! share.

use crate::protocol::ErrorBody;
use std::collections::BTreeMap;
use utoipa::openapi::response::{Response, ResponseBuilder};
use utoipa::openapi::security::{HttpAuthScheme, HttpBuilder, SecurityScheme};
use utoipa::openapi::{
    ComponentsBuilder, ContentBuilder, InfoBuilder, OpenApi, OpenApiBuilder, Ref, RefOr,
};
use utoipa::{IntoResponses, PartialSchema, ToSchema};

/// The document before the routes add their paths.
pub fn base() -> OpenApi {
    let mut components = ComponentsBuilder::new()
        .security_scheme(
            "bearer",
            SecurityScheme::Http(HttpBuilder::new().scheme(HttpAuthScheme::Bearer).build()),
        )
        .build();
    components
        .schemas
        .insert(ErrorBody::name().into_owned(), ErrorBody::schema());
    OpenApiBuilder::new()
        .info(
            InfoBuilder::new()
                .title("demsweep")
                .version(env!("CARGO_PKG_VERSION"))
                .description(Some(
                    "Parameter sweeps of quasistatic granular penetration: submit sweeps, read \
                     runs, curves and K(mu) tables (bearer token of role submit), lease and run \
                     them (role work). Every error is an ErrorBody; input errors name the field \
                     and the rule. Times are Unix ms, depths m, forces N. README \"The \
                     service\" and docs/model.md hold the semantics.",
                ))
                .build(),
        )
        .components(Some(components))
        .build()
}

fn error(description: &str) -> RefOr<Response> {
    ResponseBuilder::new()
        .description(description)
        .content(
            "application/json",
            ContentBuilder::new()
                .schema(Some(Ref::from_schema_name(ErrorBody::name())))
                .build(),
        )
        .build()
        .into()
}

fn errors(codes: &[(u16, &str)]) -> BTreeMap<String, RefOr<Response>> {
    codes
        .iter()
        .map(|(code, d)| (code.to_string(), error(d)))
        .collect()
}

const BAD_REQUEST: (u16, &str) = (400, "A path or query parameter does not parse");
const UNAUTHORIZED: (u16, &str) = (
    401,
    "No bearer token, or one that is unknown, expired or revoked",
);
const FORBIDDEN: (u16, &str) = (403, "The token's role may not use this route");
const NOT_FOUND: (u16, &str) = (404, "No such sweep, run, curve or checkpoint");
const TOO_LARGE: (u16, &str) = (413, "The body is larger than the server's limit");
const INVALID: (u16, &str) = (422, "The input breaks a rule: `field` and `rule` say which");

/// The errors of a read (GET) route.
pub struct ReadErrors;

impl IntoResponses for ReadErrors {
    fn responses() -> BTreeMap<String, RefOr<Response>> {
        errors(&[BAD_REQUEST, UNAUTHORIZED, FORBIDDEN, NOT_FOUND, INVALID])
    }
}

/// The errors of a route with a body.
pub struct InputErrors;

impl IntoResponses for InputErrors {
    fn responses() -> BTreeMap<String, RefOr<Response>> {
        let mut r = ReadErrors::responses();
        r.extend(errors(&[TOO_LARGE]));
        r
    }
}

/// A route's error set: those of a body ([`InputErrors`]) and one more status of its own.
macro_rules! input_errors_and {
    ($(#[$doc:meta])* $name:ident, $code:expr, $what:expr) => {
        $(#[$doc])*
        pub struct $name;

        impl IntoResponses for $name {
            fn responses() -> BTreeMap<String, RefOr<Response>> {
                let mut r = InputErrors::responses();
                r.extend(errors(&[($code, $what)]));
                r
            }
        }
    };
}

input_errors_and!(
    /// The errors of creating a sweep: those of a body, and 415 for a body that says it is
    /// not JSON.
    CreateErrors,
    415,
    "The body's Content-Type is not application/json"
);

input_errors_and!(
    /// The errors of cancelling a sweep: those of a body, and 409 for a sweep that has
    /// finished.
    CancelErrors,
    409,
    "The sweep has finished (every run ended): there is nothing to cancel"
);

input_errors_and!(
    /// The errors of a lease route: those of a body, and 409 for a lease that is not current.
    LeaseErrors,
    409,
    "The lease is not the run's current one (it expired and was taken over, or ended)"
);
