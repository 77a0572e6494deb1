//! The registry of one [`super::Transport`]'s ports that its waits serve: its publishers
//! ([`Keeper`]: control events to answer while the process blocks) and its subscribers
//! ([`Attacher`]: attachments to refresh before a publisher of the same process blocks).

use super::TransportError;
use iceoryx2::port::listener::Listener;
use iceoryx2::prelude::ipc;
use std::cell::RefCell;
use std::rc::{Rc, Weak};

/// A publisher the waits of its process serve (see [`super::link`]).
pub(crate) trait Keeper {
    /// The listener its subscribers' control events arrive on.
    fn control(&self) -> &Listener<ipc::Service>;
    /// Handles pending control events: delivers history to connecting subscribers.
    fn serve(&self) -> Result<(), TransportError>;
}

/// A subscriber whose attachment the waits of its process can refresh.
pub(crate) trait Attacher {
    /// Attaches to new publishers and acknowledges it.
    fn attach(&self) -> Result<(), TransportError>;
}

/// The ports of one [`super::Transport`] that its waits serve.
#[derive(Default)]
pub(crate) struct Hub {
    keepers: RefCell<Vec<Weak<dyn Keeper>>>,
    attachers: RefCell<Vec<Weak<dyn Attacher>>>,
}

impl Hub {
    pub(crate) fn register_keeper(&self, keeper: Weak<dyn Keeper>) {
        let mut keepers = self.keepers.borrow_mut();
        keepers.retain(|k| k.strong_count() > 0);
        keepers.push(keeper);
    }

    pub(crate) fn register_attacher(&self, attacher: Weak<dyn Attacher>) {
        let mut attachers = self.attachers.borrow_mut();
        attachers.retain(|a| a.strong_count() > 0);
        attachers.push(attacher);
    }

    pub(crate) fn keepers(&self) -> Vec<Rc<dyn Keeper>> {
        self.keepers
            .borrow()
            .iter()
            .filter_map(Weak::upgrade)
            .collect()
    }

    /// Lets this transport's publishers handle their control events.
    pub(crate) fn serve_keepers(&self) -> Result<(), TransportError> {
        self.keepers().iter().try_for_each(|k| k.serve())
    }

    /// Lets this transport's subscribers attach to new publishers and acknowledge it.
    pub(crate) fn attach_local(&self) -> Result<(), TransportError> {
        let attachers: Vec<_> = self
            .attachers
            .borrow()
            .iter()
            .filter_map(Weak::upgrade)
            .collect();
        attachers.iter().try_for_each(|a| a.attach())
    }
}
