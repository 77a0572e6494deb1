//! What runs, nodes and topics exist on this machine, read from iceoryx2's own registry: the
//! runs with resources (by the `imsl_<run>_` file prefixes), a run's live nodes, and its topics
//! with their publisher and subscriber counts.

use super::{Message, TransportError, Wire, run_config, split_domain};
use iceoryx2::config::Config;
use iceoryx2::node::NodeView;
use iceoryx2::prelude::*;
use imsl_common::msg::{ActuatorState, Belief, Command, FeatureSet, FrameHeader, Topic};
use std::collections::{BTreeMap, BTreeSet};

/// A live iceoryx2 node of a run.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct NodeInfo {
    pub name: String,
    pub pid: u32,
}

/// The live nodes of run `run`, sorted by name.
pub fn live_nodes(run: &str) -> Result<Vec<NodeInfo>, TransportError> {
    let config = run_config(run)?;
    let mut nodes = Vec::new();
    Node::<ipc::Service>::list(&config, |state| {
        if let NodeState::Alive(view) = state
            && let Some(details) = view.details().as_ref()
        {
            nodes.push(NodeInfo {
                name: details.name().as_str().to_string(),
                pid: details.process_id().value() as u32,
            });
        }
        CallbackProgression::Continue
    })
    .map_err(|e| TransportError::ice("node listing", run, e))?;
    nodes.sort_by(|a, b| (&a.name, a.pid).cmp(&(&b.name, b.pid)));
    Ok(nodes)
}

/// The runs with iceoryx2 resources on this machine (from the `imsl_<run>_` file prefixes); a
/// split run's hosts appear as their domains `<run>_h.<host>` ([`super::host_domain`]).
pub fn find_runs() -> BTreeSet<String> {
    let mut runs = BTreeSet::new();
    let root = Config::default().global.root_path().to_string();
    for dir in ["/dev/shm".to_string(), root] {
        let Ok(entries) = std::fs::read_dir(&dir) else {
            continue;
        };
        for entry in entries.flatten() {
            let name = entry.file_name().to_string_lossy().into_owned();
            if let Some(domain) = domain_of_file(&name) {
                runs.insert(domain);
            }
        }
    }
    runs
}

/// The domain a file named `name` belongs to: `imsl_<run>_...` or `imsl_<run>_h.<host>_...`.
pub(crate) fn domain_of_file(name: &str) -> Option<String> {
    let rest = name.strip_prefix("imsl_")?;
    let (run, rest) = rest.split_once('_')?;
    let domain = match rest.strip_prefix("h.").and_then(|r| r.split_once('_')) {
        Some((host, _)) => super::host_domain(run, host),
        None => run.to_string(),
    };
    split_domain(&domain).ok()?;
    Some(domain)
}

/// One topic of a run as `imsl topics` shows it.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct TopicInfo {
    pub topic: Topic,
    pub service: String,
    pub publishers: usize,
    pub subscribers: usize,
    /// Names of the live nodes using the service.
    pub nodes: Vec<String>,
}

fn open_counts<T: Message>(
    node: &Node<ipc::Service>,
    name: &ServiceName,
) -> Option<(usize, usize)> {
    let service = node
        .service_builder(name)
        .publish_subscribe::<Wire<T>>()
        .open()
        .ok()?;
    let d = service.dynamic_config();
    Some((d.number_of_publishers(), d.number_of_subscribers()))
}

fn frame_counts(node: &Node<ipc::Service>, name: &ServiceName) -> Option<(usize, usize)> {
    let service = node
        .service_builder(name)
        .publish_subscribe::<[u8]>()
        .user_header::<Wire<FrameHeader>>()
        .open()
        .ok()?;
    let d = service.dynamic_config();
    Some((d.number_of_publishers(), d.number_of_subscribers()))
}

/// The topics of run `run` that exist, with their port counts and nodes.
pub fn run_topics(run: &str) -> Result<Vec<TopicInfo>, TransportError> {
    let config = run_config(run)?;
    // Which nodes use which service.
    let mut users: BTreeMap<String, Vec<String>> = BTreeMap::new();
    ipc::Service::list(&config, |details| {
        let name = details.static_details.name().to_string();
        if let Some(dynamic) = &details.dynamic_details {
            let entry = users.entry(name).or_default();
            for node in &dynamic.nodes {
                if let NodeState::Alive(view) = node
                    && let Some(d) = view.details().as_ref()
                {
                    let n = d.name().as_str().to_string();
                    if !entry.contains(&n) {
                        entry.push(n);
                    }
                }
            }
        }
        CallbackProgression::Continue
    })
    .map_err(|e| TransportError::ice("service listing", run, e))?;
    let node = NodeBuilder::new()
        .name(&NodeName::new("topics").map_err(|e| TransportError::ice("node name", "topics", e))?)
        .config(&config)
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<ipc::Service>()
        .map_err(|e| TransportError::ice("node creation", run, e))?;
    let mut topics = Vec::new();
    let run_name = crate::split_domain(run)?.0;
    for topic in Topic::ALL {
        let service = topic.service_name(run_name);
        if !users.contains_key(&service) {
            continue;
        }
        let name = ServiceName::new(&service)
            .map_err(|e| TransportError::ice("service name", &service, e))?;
        let counts = match topic {
            Topic::ActuatorState => open_counts::<ActuatorState>(&node, &name),
            Topic::Frame => frame_counts(&node, &name),
            Topic::Features => open_counts::<FeatureSet>(&node, &name),
            Topic::Belief => open_counts::<Belief>(&node, &name),
            Topic::Command => open_counts::<Command>(&node, &name),
        };
        let Some((publishers, subscribers)) = counts else {
            continue;
        };
        let mut nodes = users.remove(&service).unwrap_or_default();
        nodes.retain(|n| n != "topics");
        nodes.sort();
        topics.push(TopicInfo {
            topic,
            service,
            publishers,
            subscribers,
            nodes,
        });
    }
    Ok(topics)
}
