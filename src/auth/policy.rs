//! Who may do what: role × permission × scope → allow or deny. Pure (no HTTP, no SQL), so the
//! whole matrix is unit-tested here; `api::access` maps each route to one [`Permission`].

use std::collections::BTreeSet;
use std::fmt;
use std::str::FromStr;

use crate::model::MapId;

/// The four kinds of callers of `../shared/API.md` ("Access control").
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Role {
    /// Creates its sessions, uploads into them, relocalizes, reads its maps.
    Robot,
    /// Everything on its maps: sessions, merge, cull, settings, vocabulary, delete.
    Operator,
    /// Read only: maps, stats, trajectories, keyframes, jobs, dashboard, metrics.
    Viewer,
    /// Tokens, the audit log, and everything on all maps.
    Admin,
}

impl Role {
    pub const ALL: [Role; 4] = [Role::Robot, Role::Operator, Role::Viewer, Role::Admin];

    pub fn as_str(self) -> &'static str {
        match self {
            Role::Robot => "robot",
            Role::Operator => "operator",
            Role::Viewer => "viewer",
            Role::Admin => "admin",
        }
    }
}

impl fmt::Display for Role {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

impl FromStr for Role {
    type Err = String;

    fn from_str(s: &str) -> Result<Role, String> {
        Role::ALL
            .into_iter()
            .find(|r| r.as_str() == s)
            .ok_or_else(|| format!("unknown role {s:?}: robot, operator, viewer or admin"))
    }
}

/// The maps a token may see: all of them, or a list.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Scope {
    All,
    Maps(BTreeSet<MapId>),
}

impl Scope {
    pub fn sees(&self, map: MapId) -> bool {
        match self {
            Scope::All => true,
            Scope::Maps(maps) => maps.contains(&map),
        }
    }

    /// `"*"` or a comma-separated list of map ids (the CLI's `--maps`).
    pub fn parse_list(s: &str) -> Result<Scope, String> {
        if s.trim() == "*" {
            return Ok(Scope::All);
        }
        let maps = s
            .split(',')
            .map(|m| canonical_map_id(m.trim()).ok_or_else(|| format!("{m:?} is not a map id")))
            .collect::<Result<BTreeSet<_>, _>>()?;
        if maps.is_empty() { Err("the scope names no map".into()) } else { Ok(Scope::Maps(maps)) }
    }
}

/// A map id exactly as the server writes it (`1`, not `01` or `+1`).
pub fn canonical_map_id(s: &str) -> Option<MapId> {
    s.parse::<MapId>().ok().filter(|m| m.to_string() == s)
}

/// What a route needs (`api::access::RULES` names one per route).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Permission {
    /// Health, readiness, the OpenAPI text: no token.
    Public,
    /// `GET /metrics`: viewer and above (or public by configuration).
    Metrics,
    /// `GET /v1/maps`: every role; the answer lists only the maps in the token's scope.
    ListMaps,
    /// `POST /v1/maps`: operators (and admins) whose scope is all maps.
    CreateMap,
    /// Read a map's data: maps, sessions, keyframes, stats, trajectories, vocabulary, jobs.
    Read,
    /// Start a session on a map.
    CreateSession,
    /// Upload keyframes into a session (a robot: only into sessions it created).
    Upload,
    /// Relocalize and retrieve against a map.
    Relocalize,
    /// Change a map: close sessions, merge, cull, settings, vocabulary, delete.
    Manage,
    /// Tokens and the audit log.
    Admin,
}

impl Permission {
    pub const ALL: [Permission; 10] = [
        Permission::Public,
        Permission::Metrics,
        Permission::ListMaps,
        Permission::CreateMap,
        Permission::Read,
        Permission::CreateSession,
        Permission::Upload,
        Permission::Relocalize,
        Permission::Manage,
        Permission::Admin,
    ];

    /// Whether the permission is about one map (whose id the scope must contain).
    pub fn is_per_map(self) -> bool {
        matches!(
            self,
            Permission::Read
                | Permission::CreateSession
                | Permission::Upload
                | Permission::Relocalize
                | Permission::Manage
        )
    }
}

/// The map a request is about, as the route names it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Target {
    /// The route is not about one map.
    None,
    /// A well-formed map id (it may or may not exist: the decision never depends on that).
    Map(MapId),
    /// A path segment that is no map id; only a token seeing all maps reaches its 404.
    Malformed,
}

/// The decision for one request.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Decision {
    Allow,
    /// Allowed if the session the request names was created by this token.
    AllowOwnSession,
    Deny,
}

fn role_has(role: Role, permission: Permission) -> bool {
    use Permission as P;
    match role {
        Role::Admin => true,
        Role::Operator => !matches!(permission, P::Admin),
        Role::Viewer => matches!(permission, P::Public | P::Metrics | P::ListMaps | P::Read),
        Role::Robot => matches!(
            permission,
            P::Public | P::ListMaps | P::Read | P::CreateSession | P::Upload | P::Relocalize
        ),
    }
}

/// Role × permission × scope → the decision. The map's existence is never an input, so a token
/// that may not see a map gets the same answer for it whether or not the map exists.
pub fn decide(role: Role, scope: &Scope, permission: Permission, target: Target) -> Decision {
    if permission == Permission::Public {
        return Decision::Allow;
    }
    if !role_has(role, permission) {
        return Decision::Deny;
    }
    // Admins see every map whatever their stored scope says.
    let scope = if role == Role::Admin { &Scope::All } else { scope };
    if permission == Permission::CreateMap && *scope != Scope::All {
        return Decision::Deny;
    }
    if permission.is_per_map() {
        let visible = match target {
            Target::Map(map) => scope.sees(map),
            Target::Malformed | Target::None => *scope == Scope::All,
        };
        if !visible {
            return Decision::Deny;
        }
    }
    if permission == Permission::Upload && role == Role::Robot {
        return Decision::AllowOwnSession;
    }
    Decision::Allow
}

#[cfg(test)]
mod tests {
    use super::*;

    fn maps(ids: &[i64]) -> Scope {
        Scope::Maps(ids.iter().copied().map(MapId).collect())
    }

    /// The whole role × permission matrix on a map inside the scope.
    #[test]
    fn role_matrix_inside_the_scope() {
        use Decision::{Allow as A, AllowOwnSession as O, Deny as D};
        use Permission as P;
        // Columns: Public, Metrics, ListMaps, CreateMap, Read, CreateSession, Upload,
        // Relocalize, Manage, Admin.
        let expected: [(Role, [Decision; 10]); 4] = [
            (Role::Robot, [A, D, A, D, A, A, O, A, D, D]),
            (Role::Operator, [A, A, A, A, A, A, A, A, A, D]),
            (Role::Viewer, [A, A, A, D, A, D, D, D, D, D]),
            (Role::Admin, [A, A, A, A, A, A, A, A, A, A]),
        ];
        for (role, row) in expected {
            for (permission, want) in P::ALL.into_iter().zip(row) {
                let got = decide(role, &Scope::All, permission, Target::Map(MapId(1)));
                assert_eq!(got, want, "{role} {permission:?} with scope *");
                // A scoped token inside its scope gets the same answers, except creating maps.
                let scoped = decide(role, &maps(&[1, 2]), permission, Target::Map(MapId(2)));
                let want = if permission == P::CreateMap && role != Role::Admin { D } else { want };
                assert_eq!(scoped, want, "{role} {permission:?} with scope [1, 2]");
            }
        }
    }

    #[test]
    fn a_map_outside_the_scope_is_denied_for_every_per_map_permission() {
        for role in [Role::Robot, Role::Operator, Role::Viewer] {
            for permission in Permission::ALL.into_iter().filter(|p| p.is_per_map()) {
                for target in [Target::Map(MapId(3)), Target::Malformed, Target::None] {
                    assert_eq!(
                        decide(role, &maps(&[1, 2]), permission, target),
                        Decision::Deny,
                        "{role} {permission:?} {target:?}"
                    );
                }
            }
            // Not about one map: the scope does not matter.
            assert_eq!(
                decide(role, &maps(&[1]), Permission::ListMaps, Target::None),
                Decision::Allow
            );
        }
    }

    #[test]
    fn admins_see_every_map_and_a_malformed_id_reaches_the_handler_only_with_all_maps() {
        let d = decide(Role::Admin, &maps(&[1]), Permission::Manage, Target::Map(MapId(9)));
        assert_eq!(d, Decision::Allow);
        let d = decide(Role::Operator, &Scope::All, Permission::Read, Target::Malformed);
        assert_eq!(d, Decision::Allow);
        let d = decide(Role::Operator, &maps(&[1]), Permission::CreateMap, Target::None);
        assert_eq!(d, Decision::Deny);
    }

    #[test]
    fn scopes_and_roles_parse() {
        assert_eq!(Scope::parse_list("*"), Ok(Scope::All));
        assert_eq!(Scope::parse_list("1, 3"), Ok(maps(&[1, 3])));
        assert!(Scope::parse_list("01").is_err());
        assert!(Scope::parse_list("").is_err());
        assert!(Scope::parse_list("1,x").is_err());
        for role in Role::ALL {
            assert_eq!(role.as_str().parse::<Role>(), Ok(role));
        }
        assert!("root".parse::<Role>().is_err());
        assert_eq!(canonical_map_id("12"), Some(MapId(12)));
        assert_eq!(canonical_map_id("+12"), None);
    }
}
