//! Creating a map: its row, then (unless the server runs without it) the generic vocabulary, so
//! the map answers relocalization from its first keyframe.

use super::{App, ServiceResult};
use crate::model::MapInfo;

/// Create the map `name` (already validated). A failure to adopt the generic vocabulary after
/// the map's row committed is logged, not returned: the map exists, and the next start or the
/// storage watch's catch-up adopts it.
pub async fn create(app: &App, name: &str) -> ServiceResult<MapInfo> {
    let map = app.store.create_map(name).await?;
    if app.tasks.adopts_generic_vocabulary() {
        let index = app.indexes.map(map.id);
        if let Err(e) =
            crate::tasks::vocabulary::adopt_generic(app.store.as_ref(), &index, map.id).await
        {
            tracing::warn!(map = %map.id, error = %e, "adopting the generic vocabulary failed");
        }
    }
    Ok(map)
}
