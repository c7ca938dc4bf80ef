//! Number types for the OpenAPI document only: the bounds the validator
//! ([`super::validate`]) enforces on every element of an array, where a field's
//! own `minimum`/`maximum` cannot say it. A field uses one as
//! `schema(value_type = Vec<bounds::Positive>)`; its Rust type stays `Vec<f64>`.
//! `tests/python/contract.py` walks every bound of the document and checks that
//! the server refuses a value beyond it, at its pointer, and accepts the bound.

use utoipa::openapi::schema::{KnownFormat, ObjectBuilder, SchemaFormat, Type};
use utoipa::openapi::{RefOr, Schema};

use super::validate::{MAX_GAIN, MAX_GRAVITY, MAX_INERTIA, MAX_LENGTH, MAX_TORQUE};

fn number() -> ObjectBuilder {
    ObjectBuilder::new()
        .schema_type(Type::Number)
        .format(Some(SchemaFormat::KnownFormat(KnownFormat::Double)))
}

macro_rules! bounded {
    ($(#[doc = $doc:literal])* $name:ident, |$n:ident| $build:expr) => {
        $(#[doc = $doc])*
        pub struct $name;
        impl utoipa::PartialSchema for $name {
            fn schema() -> RefOr<Schema> {
                let $n = number();
                RefOr::T(Schema::Object($build.description(Some(concat!($($doc),*).trim())).build()))
            }
        }
        impl utoipa::ToSchema for $name {}
    };
}

bounded!(
    /// A number greater than zero.
    Positive,
    |n| n.exclusive_minimum(Some(0.0))
);
bounded!(
    /// A number of at least zero.
    NonNegative,
    |n| n.minimum(Some(0.0))
);
bounded!(
    /// A gain greater than zero and at most 1e9 (beyond it computed torques overflow).
    PositiveGain,
    |n| n.exclusive_minimum(Some(0.0)).maximum(Some(MAX_GAIN))
);
bounded!(
    /// A gain of at least zero and at most 1e9 (beyond it computed torques overflow).
    NonNegativeGain,
    |n| n.minimum(Some(0.0)).maximum(Some(MAX_GAIN))
);
bounded!(
    /// A torque, N m, greater than zero and at most 1e9.
    PositiveTorque,
    |n| n.exclusive_minimum(Some(0.0)).maximum(Some(MAX_TORQUE))
);
bounded!(
    /// A torque, N m, within [-1e9, 1e9].
    TorqueMagnitude,
    |n| n.minimum(Some(-MAX_TORQUE)).maximum(Some(MAX_TORQUE))
);
bounded!(
    /// A torque level or coefficient (N m, N m s/rad), within [0, 1e9].
    NonNegativeTorqueCoefficient,
    |n| n.minimum(Some(0.0)).maximum(Some(MAX_TORQUE))
);
bounded!(
    /// An inertia, kg m^2, greater than zero and at most 1e6.
    PositiveInertia,
    |n| n.exclusive_minimum(Some(0.0)).maximum(Some(MAX_INERTIA))
);
bounded!(
    /// An inertia tensor's component, kg m^2, within [-1e6, 1e6].
    InertiaComponent,
    |n| n.minimum(Some(-MAX_INERTIA)).maximum(Some(MAX_INERTIA))
);
bounded!(
    /// A position's component, m, within [-1e3, 1e3].
    LengthComponent,
    |n| n.minimum(Some(-MAX_LENGTH)).maximum(Some(MAX_LENGTH))
);
bounded!(
    /// A gravity vector's component, m/s^2, within [-1e3, 1e3].
    GravityComponent,
    |n| n.minimum(Some(-MAX_GRAVITY)).maximum(Some(MAX_GRAVITY))
);

bounded!(
    /// Gamma of the fuzzy compensator's eq. (21), within [1e-9, 1e9]: read as a rate or as its inverse, the adaptation rate is finite.
    FuzzyGamma,
    |n| n.minimum(Some(super::controller::MIN_GAMMA)).maximum(Some(MAX_GAIN))
);

/// A per-joint vector's schema ([`super::PerJoint`]): one number of a bound for every joint,
/// or an array of them, one per joint.
fn per_joint<B: utoipa::ToSchema>() -> RefOr<Schema> {
    use utoipa::openapi::Ref;
    use utoipa::openapi::schema::{ArrayBuilder, OneOfBuilder};
    let mut one = Ref::from_schema_name(B::name());
    one.description = "One value for every joint.".into();
    let each = ArrayBuilder::new()
        .items(RefOr::Ref(Ref::from_schema_name(B::name())))
        .description(Some("One value per joint."));
    RefOr::T(Schema::OneOf(OneOfBuilder::new().item(RefOr::Ref(one)).item(each).build()))
}

macro_rules! per_joint {
    ($($name:ident of $bound:ident),* $(,)?) => {$(
        #[doc = concat!("A per-joint vector of [`", stringify!($bound), "`]: one for every joint, or one per joint.")]
        pub struct $name;
        impl utoipa::PartialSchema for $name {
            fn schema() -> RefOr<Schema> {
                per_joint::<$bound>()
            }
        }
        impl utoipa::ToSchema for $name {
            fn schemas(schemas: &mut Vec<(String, RefOr<Schema>)>) {
                schemas.push((<$bound as utoipa::ToSchema>::name().into_owned(), <$bound as utoipa::PartialSchema>::schema()));
            }
        }
    )*};
}

per_joint!(
    PerJointGamma of FuzzyGamma,
    PerJointNonNegative of NonNegative,
    PerJointPositiveGain of PositiveGain,
    PerJointNonNegativeGain of NonNegativeGain,
    PerJointPositiveInertia of PositiveInertia,
);
