//! The five services of a run, in pipeline order.

/// The five services of a run.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Service {
    Camera,
    FeatureExtraction,
    AspectInference,
    Learner,
    Actuator,
}

impl Service {
    /// Every service, in pipeline order.
    pub const ALL: [Service; 5] = [
        Service::Camera,
        Service::FeatureExtraction,
        Service::AspectInference,
        Service::Learner,
        Service::Actuator,
    ];

    /// The service's command-line name.
    pub fn name(self) -> &'static str {
        match self {
            Service::Camera => "camera",
            Service::FeatureExtraction => "feature-extraction",
            Service::AspectInference => "aspect-inference",
            Service::Learner => "learner",
            Service::Actuator => "actuator",
        }
    }
}

/// The position of `service` in [`Service::ALL`].
pub fn service_index(service: Service) -> usize {
    Service::ALL
        .iter()
        .position(|&s| s == service)
        .unwrap_or_default()
}
