//! The iceoryx2 services of chunk sampling, opened alike by client and server: the
//! request-response service `chunk/<server>`, the request event service (wakes the server) and each
//! client's response event service `chunk/response/<client id>` (wakes that client).

use iceoryx2::service::port_factory::event::PortFactory as EventFactory;
use iceoryx2::service::port_factory::request_response::PortFactory as RrFactory;

use super::wire::{ChunkRequestHeader, ChunkResponseHeader};
use crate::error::{IpcError, ice};
use crate::ipc::{Ipc, Svc, names, retry_in_flux};

pub(super) type Factory = RrFactory<Svc, [f32], ChunkRequestHeader, [f32], ChunkResponseHeader>;

/// Opens (or creates) the request-response service of inference server `server`.
pub(super) fn open_chunk_service(ipc: &Ipc, server: usize) -> Result<(Factory, String), IpcError> {
    let full = ipc.service_name(&names::chunk_service(server));
    let name = ipc.iox_name(&full)?;
    let l = ipc.limits();
    let f = retry_in_flux(|| {
        ipc.node
            .service_builder(&name)
            .request_response::<[f32], [f32]>()
            .request_user_header::<ChunkRequestHeader>()
            .response_user_header::<ChunkResponseHeader>()
            .max_clients(l.max_chunk_clients)
            .max_servers(l.max_chunk_servers)
            .max_nodes(l.max_chunk_clients + l.max_chunk_servers + 4)
            .max_active_requests_per_client(l.max_in_flight)
            .max_response_buffer_size(1)
            .max_borrowed_responses_per_pending_response(1)
            .max_loaned_requests(1)
            // a request whose PendingResponse was dropped (cancelled) is not served
            .enable_fire_and_forget_requests(false)
            .enable_safe_overflow_for_requests(true)
            .enable_safe_overflow_for_responses(true)
            .open_or_create()
            .map_err(ice(format!("open service {full}")))
    })?;
    Ok((f, full))
}

pub(super) fn request_event(ipc: &Ipc, full: &str) -> Result<EventFactory<Svc>, IpcError> {
    let l = ipc.limits();
    ipc.event_service(full, l.max_chunk_clients, l.max_chunk_servers)
}

pub(super) fn response_event_name(ipc: &Ipc, client_id: u128) -> String {
    ipc.service_name(&format!("{}/{client_id:032x}", names::CHUNK_RESPONSE))
}

pub(super) fn response_event(ipc: &Ipc, full: &str) -> Result<EventFactory<Svc>, IpcError> {
    ipc.event_service(full, ipc.limits().max_chunk_servers, 1)
}
