//! Rigs that follow a subject by its name ([`MocapRig::following`](super::MocapRig::following),
//! [`MocapQuadruped::following`](super::MocapQuadruped::following)): the name is looked up among the
//! subjects each frame until one has it, and again whenever that subject is despawned (a source re-opened,
//! a subject replaced), so a rig may be spawned before, after or without its subject.

use super::reconstruction::MocapSubject;
use bevy::ecs::component::Mutable;
use bevy::prelude::*;

/// The subjects a name is looked up among: their setup name and, where they have one, their `Name`.
pub(crate) type Subjects<'w, 's> =
    Query<'w, 's, (Entity, &'static MocapSubject, Option<&'static Name>)>;

/// A component that may name the subject it follows.
pub(crate) trait FollowsSubject: Component<Mutability = Mutable> {
    /// The subject's name to follow, if the component was made with one.
    fn subject_name(&self) -> Option<&str>;
    /// The subject entity followed now (`Entity::PLACEHOLDER` while none has the name).
    fn subject(&self) -> Entity;
    /// Follows `subject` from now on, or says why none is followed.
    fn set_followed(&mut self, subject: Entity, problem: Option<String>);
    /// Why no subject is followed, as last said.
    fn follow_problem(&self) -> Option<&str>;
}

/// Whether `name` is the subject's setup name or its `Name`.
fn is_named(name: &str, subject: &MocapSubject, bevy_name: Option<&Name>) -> bool {
    subject.setup_subject == name || bevy_name.is_some_and(|n| n.as_str() == name)
}

/// Points every `T` that names its subject at the subject of that name. Writes a component only when what
/// it follows changes, so change detection sees real changes only.
pub(crate) fn follow_named_subjects<T: FollowsSubject>(
    mut followers: Query<(Entity, &mut T)>,
    subjects: Subjects,
) {
    for (owner, mut follower) in &mut followers {
        let Some(name) = follower.subject_name() else {
            continue;
        };
        let current = follower.subject();
        if subjects
            .get(current)
            .is_ok_and(|(_, s, n)| is_named(name, s, n))
        {
            continue;
        }
        let found = subjects
            .iter()
            .find(|(_, s, n)| is_named(name, s, *n))
            .map(|(e, _, _)| e);
        match found {
            Some(subject) => follower.set_followed(subject, None),
            None => {
                // Before the plugin has spawned any subject there is nothing to say yet.
                let problem = (!subjects.is_empty()).then(|| {
                    let mut known: Vec<&str> = subjects
                        .iter()
                        .map(|(_, s, _)| s.setup_subject.as_str())
                        .collect();
                    known.sort_unstable();
                    format!(
                        "no subject is named `{name}` (the subjects: {})",
                        known.join(", ")
                    )
                });
                if current != Entity::PLACEHOLDER || follower.follow_problem() != problem.as_deref()
                {
                    if let Some(why) = &problem {
                        warn!("wip_mocap: the rig of {owner} does not move: {why}");
                    }
                    follower.set_followed(Entity::PLACEHOLDER, problem);
                }
            }
        }
    }
}
