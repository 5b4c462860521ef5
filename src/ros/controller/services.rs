//! The controller's model services (`~/freeze_learning`, `~/save_model`, `~/reset_model`) and
//! its client of the plant's reset service (trials-mode exploration).
//!
//! Why apart from the event loop: each service is a request, an answer computed from the core,
//! and a reply; none of that is timing-critical, and keeping the wire side here leaves the loop
//! with one line per request kind. The reset client is a single call in flight at a time; the
//! core decides when it needs one and re-asks after its own timeout.

use super::super::msgs::{self, *};
use super::super::{qos, RosError};
use crate::online::OnlineController;
use futures::StreamExt;
use ros2_client::{Client, Node, RmwRequestId, Server, ServiceMapping};
use std::future::Future;
use std::pin::Pin;
use std::time::{Duration, Instant};
use tracing::warn;

/// A model service request.
#[derive(Clone, Copy, Debug)]
pub(super) enum ModelRequest {
    /// `~/reset_model`: drop model and data, explore again.
    Reset,
    /// `~/save_model`: write the model to `koopman.save_path`.
    Save,
    /// `~/freeze_learning`: keep (true) or resume refitting (false).
    Freeze(bool),
}

/// The three model services.
pub(super) struct ModelServices {
    reset: Server<TriggerRequest, TriggerResponse>,
    save: Server<TriggerRequest, TriggerResponse>,
    freeze: Server<SetBoolRequest, TriggerResponse>,
}

impl ModelServices {
    /// Create them under the node's private namespace.
    pub(super) fn new(
        node: &mut Node,
        names: &super::super::args::Names,
        mapping: ServiceMapping,
    ) -> Result<Self, RosError> {
        let q = qos::service;
        let trigger = msgs::types::trigger();
        Ok(Self {
            reset: node.create_server(
                mapping,
                &names.name("~/reset_model")?,
                &trigger,
                q(),
                q(),
            )?,
            save: node.create_server(mapping, &names.name("~/save_model")?, &trigger, q(), q())?,
            freeze: node.create_server(
                mapping,
                &names.name("~/freeze_learning")?,
                &msgs::types::set_bool(),
                q(),
                q(),
            )?,
        })
    }

    /// The requests of all three, as one stream (undecodable ones are dropped).
    pub(super) fn requests(
        &self,
    ) -> impl futures::Stream<Item = (RmwRequestId, ModelRequest)> + '_ {
        let ok = |r: Option<(RmwRequestId, ModelRequest)>| std::future::ready(r);
        let reset = self
            .reset
            .receive_request_stream()
            .filter_map(move |r| ok(r.ok().map(|(id, _)| (id, ModelRequest::Reset))));
        let save = self
            .save
            .receive_request_stream()
            .filter_map(move |r| ok(r.ok().map(|(id, _)| (id, ModelRequest::Save))));
        let freeze = self
            .freeze
            .receive_request_stream()
            .filter_map(move |r| ok(r.ok().map(|(id, q)| (id, ModelRequest::Freeze(q.data)))));
        futures::stream::select(futures::stream::select(reset, freeze), save)
    }

    /// Send `resp` to the request `id` of kind `req`.
    pub(super) async fn reply(&self, req: ModelRequest, id: RmwRequestId, resp: TriggerResponse) {
        let server = match req {
            ModelRequest::Reset => &self.reset,
            ModelRequest::Save => &self.save,
            ModelRequest::Freeze(_) => {
                let _ = self.freeze.async_send_response(id, resp).await;
                return;
            }
        };
        let _ = server.async_send_response(id, resp).await;
    }
}

/// Carry out a model request on the core at controller time `t`; the answer to send back.
pub(super) fn answer(
    core: &mut OnlineController,
    save_path: &str,
    t: f64,
    req: ModelRequest,
) -> TriggerResponse {
    let reply = |success: bool, message: String| TriggerResponse { success, message };
    match req {
        ModelRequest::Reset => {
            core.reset_model(t);
            reply(true, "model and data dropped; exploring".into())
        }
        ModelRequest::Freeze(frozen) => {
            core.freeze_learning(frozen);
            let message = if frozen {
                "learning frozen: the model in use stays"
            } else {
                "learning resumed"
            };
            reply(true, message.into())
        }
        ModelRequest::Save => match core.model() {
            None => reply(false, "no model yet".into()),
            Some(m) => match super::autosave::write_model(std::path::Path::new(save_path), m) {
                Ok(()) => reply(
                    true,
                    format!("model v{} saved to {save_path}", core.model_version()),
                ),
                Err(e) => reply(false, e),
            },
        },
    }
}

/// The client of the plant's `~/reset_state`.
pub(super) type ResetClient = Client<ResetStateRequest, ResetStateResponse>;

/// Create the reset client (trials-mode exploration only).
pub(super) fn reset_client(
    node: &mut Node,
    names: &super::super::args::Names,
    mapping: ServiceMapping,
    service: &str,
) -> Result<ResetClient, RosError> {
    Ok(node.create_client(
        mapping,
        &names.name(service)?,
        &msgs::types::reset_state(),
        qos::service(),
        qos::service(),
    )?)
}

type ResetReply = Result<ResetStateResponse, ros2_client::service::CallServiceError<()>>;
type ResetFut<'a> = Pin<Box<dyn Future<Output = ResetReply> + 'a>>;

/// At most one `reset_state` call in flight, and when it started.
pub(super) struct ResetCall<'a> {
    client: Option<&'a ResetClient>,
    call: Option<(ResetFut<'a>, Instant)>,
}

impl<'a> ResetCall<'a> {
    /// Calls through `client` (none: the core never asks).
    pub(super) fn new(client: Option<&'a ResetClient>) -> Self {
        Self { client, call: None }
    }

    /// Whether a call waits for its reply.
    pub(super) fn in_flight(&self) -> bool {
        self.call.is_some()
    }

    /// Wait for the reply of the call in flight (pending forever if there is none); whether
    /// the plant reset. Cancel-safe: dropped before the reply, the call stays in flight.
    pub(super) async fn reply(&mut self, node: &str) -> bool {
        let Some((fut, _)) = self.call.as_mut() else {
            return std::future::pending().await;
        };
        let res = fut.as_mut().await;
        self.call = None;
        match res {
            Ok(r) if r.success => true,
            Ok(r) => {
                warn!(node = %node, message = %r.message, "reset_state refused");
                false
            }
            Err(e) => {
                warn!(node = %node, error = ?e, "reset_state call failed");
                false
            }
        }
    }

    /// Start a call if the core asks for one; a call unanswered for 2 s is given up (the core
    /// re-asks after its own timeout).
    pub(super) fn start_if_asked(&mut self, core: &mut OnlineController) {
        let Some(client) = self.client else { return };
        if self
            .call
            .as_ref()
            .is_some_and(|(_, since)| since.elapsed() > Duration::from_secs(2))
        {
            self.call = None;
        }
        if self.call.is_none() {
            if let Some(x0) = core.take_reset_request() {
                let fut: ResetFut<'a> =
                    Box::pin(client.async_call_service(ResetStateRequest { state: x0 }));
                self.call = Some((fut, Instant::now()));
            }
        }
    }
}
