//! The `Node` trait: a participant the scheduler steps once per tick.
//!
//! Contract: `start` once before the first tick, `step` with every tick in
//! index order (never skipped, so a late tick is still the same tick),
//! `stop` once at the end, also after an error. A node reads its inputs from
//! the bus and publishes its outputs there; it never reads a clock.

use skyframe_msgs::Tick;

/// A node's failure, with the node's name.
#[derive(Debug, thiserror::Error)]
#[error("node `{node}` failed to {action}: {source}")]
pub struct NodeError {
    pub node: &'static str,
    pub action: &'static str,
    pub source: Box<dyn std::error::Error + Send + Sync>,
}

impl NodeError {
    pub fn new(
        node: &'static str,
        action: &'static str,
        source: impl Into<Box<dyn std::error::Error + Send + Sync>>,
    ) -> Self {
        Self {
            node,
            action,
            source: source.into(),
        }
    }
}

/// A participant of the loop.
pub trait Node {
    fn name(&self) -> &'static str;
    fn start(&mut self) -> Result<(), NodeError> {
        Ok(())
    }
    fn step(&mut self, tick: Tick) -> Result<(), NodeError>;
    fn stop(&mut self) -> Result<(), NodeError> {
        Ok(())
    }
}

impl<N: Node + ?Sized> Node for Box<N> {
    fn name(&self) -> &'static str {
        (**self).name()
    }
    fn start(&mut self) -> Result<(), NodeError> {
        (**self).start()
    }
    fn step(&mut self, tick: Tick) -> Result<(), NodeError> {
        (**self).step(tick)
    }
    fn stop(&mut self) -> Result<(), NodeError> {
        (**self).stop()
    }
}
