//! Nodes and services of the namespace, and the cleanup of dead ones.

use iceoryx2::node::NodeView;
use iceoryx2::prelude::*;

/// Removes the stale resources of every dead node, through iceoryx2's own API.
pub fn cleanup() -> anyhow::Result<()> {
    let config = ipc_types::services::config()?;
    let mut removed = 0;
    let mut failed = Vec::new();
    Node::<ipc::Service>::list(&config, |state| {
        if let NodeState::Dead(view) = state {
            let id = *view.id();
            match view.try_remove_stale_resources() {
                Ok(_) => removed += 1,
                Err(e) => failed.push(format!("{id}: {e:?}")),
            }
        }
        CallbackProgression::Continue
    })
    .map_err(|e| anyhow::anyhow!("listing nodes: {e:?}"))?;
    println!("removed the resources of {removed} dead node(s)");
    anyhow::ensure!(failed.is_empty(), "could not clean up: {}", failed.join(", "));
    Ok(())
}

/// Prints nodes (with their state) and services.
pub fn list() -> anyhow::Result<()> {
    let config = ipc_types::services::config()?;
    for line in node_lines(&config)? {
        println!("node {line}");
    }
    for line in service_lines(&config)? {
        println!("service {line}");
    }
    Ok(())
}

/// Fails if anything of the namespace remains; removes the namespace itself otherwise.
pub fn leftovers() -> anyhow::Result<()> {
    let config = ipc_types::services::config()?;
    let left: Vec<String> = node_lines(&config)?.into_iter().chain(service_lines(&config)?).collect();
    anyhow::ensure!(left.is_empty(), "iceoryx2 resources remain: {}", left.join("; "));
    ipc_types::services::remove_namespace_if_empty(&config)?;
    println!("no iceoryx2 nodes or services remain; namespace removed");
    Ok(())
}

fn node_lines(config: &Config) -> anyhow::Result<Vec<String>> {
    let mut lines = Vec::new();
    Node::<ipc::Service>::list(config, |state| {
        lines.push(match state {
            NodeState::Alive(v) => {
                let name = v.details().as_ref().map(|d| d.name().to_string()).unwrap_or_default();
                format!("alive {} {name}", v.id())
            }
            NodeState::Dead(v) => {
                let name = v.details().as_ref().map(|d| d.name().to_string()).unwrap_or_default();
                format!("dead {} {name}", v.id())
            }
            NodeState::Inaccessible(id) => format!("inaccessible {id}"),
            NodeState::Undefined(id) => format!("undefined {id}"),
        });
        CallbackProgression::Continue
    })
    .map_err(|e| anyhow::anyhow!("listing nodes: {e:?}"))?;
    Ok(lines)
}

fn service_lines(config: &Config) -> anyhow::Result<Vec<String>> {
    let mut lines = Vec::new();
    ipc::Service::list(config, |svc| {
        let s = &svc.static_details;
        lines.push(format!("{} {}", s.messaging_pattern(), s.name()));
        CallbackProgression::Continue
    })
    .map_err(|e| anyhow::anyhow!("listing services: {e:?}"))?;
    Ok(lines)
}
