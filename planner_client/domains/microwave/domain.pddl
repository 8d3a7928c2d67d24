; The DiMSam microwave domain: the Panda on its rail pushes an articulated object it knows
; only by point clouds (latent states z from the encoder, predicted ones from DiffPush), and
; moves rigid boxes of known size (on the table, or stowed inside the object's cavity).
; Continuous values (latent states, trajectories, poses) come from streams (streams.py); the
; learned predicates are streams calling the sampler service.
;
; Every action starts and ends with the arm at its rest configuration: its trajectory holds
; the arm's own motions (MoveArm) there and back, planned by the action's stream around the
; object at the state it is in (docs/decisions/0015-tamp-actions-carry-their-arm-motions.md).
(define (domain dimsam-microwave)
  (:requirements :strips :equality :negative-preconditions :derived-predicates
                 :existential-preconditions)
  (:predicates
    ; static, certified by streams or given
    (articulated ?o) (box ?b) (other ?b ?b2) (latent ?o ?z) (pose ?b ?p) (tablepose ?b ?p)
    (stowpose ?b ?p)
    (pickable ?b ?p)                       ; b picked up at p: on the table (initial or placed)
    (stowfor ?b ?p1 ?p ?o ?z)              ; stow pose p of b picked at p1: the way in clear
                                           ; with o at state z
    (stowat ?b ?p ?o ?z)                   ; stow pose p of b sampled with o at state z
    (traj ?t) (pushtraj ?tr)
    (diffpush ?o ?z1 ?tr ?z2)              ; DiffPush: a push of o from z1 to z2, with the
                                           ; arm's motions to its start and back
    (pickplace ?b ?p1 ?p2 ?t ?o ?z)        ; pick b at p1, carry, place at p2, o at state z
    (carries ?t ?b)                        ; the motion t carries box b
    (doorclosed ?o ?z) (dooropen ?o ?z)    ; learned door classifiers on z
    (cfreepose ?b ?p ?b2 ?p2)              ; boxes apart (true geometry)
    (cfreetraj ?t ?b2 ?p2)                 ; arm (and held box) clear of b2 at p2 (true geometry)
    (cfreepush ?tr ?b2 ?p2)                ; every z_t of the push clear of b2 at p2 (learned
                                           ; PairwiseCollision), and the arm (true geometry)
    (cfreeplace ?b ?p ?o ?z)               ; o at state z clear of b at p (PairwiseCollision)
    ; fluents
    (atpose ?b ?p) (atlatent ?o ?z)
    ; derived
    (unsafepose ?b ?p) (unsafetraj ?t ?b) (unsafepush ?tr) (stowed ?b))

  ; pick b at p1 and place it at p2 on the table
  (:action move
    :parameters (?b ?p1 ?p2 ?t ?o ?z)
    :precondition (and (tablepose ?b ?p2) (pickplace ?b ?p1 ?p2 ?t ?o ?z) (atpose ?b ?p1)
                       (atlatent ?o ?z) (cfreeplace ?b ?p2 ?o ?z)
                       (not (unsafepose ?b ?p2)) (not (unsafetraj ?t ?b)))
    :effect (and (atpose ?b ?p2) (not (atpose ?b ?p1))))

  ; pick b at p1 and place it at p2 inside the articulated object's cavity
  (:action stow
    :parameters (?b ?p1 ?p2 ?t ?o ?z)
    :precondition (and (stowpose ?b ?p2) (pickplace ?b ?p1 ?p2 ?t ?o ?z) (atpose ?b ?p1)
                       (atlatent ?o ?z) (cfreeplace ?b ?p2 ?o ?z)
                       (not (unsafepose ?b ?p2)) (not (unsafetraj ?t ?b)))
    :effect (and (atpose ?b ?p2) (not (atpose ?b ?p1))))

  ; the paper's Push: DiffPush(o, z_1, q_1, ..., z_T, q_T), not Unsafe(o, z_t) for every t
  (:action push
    :parameters (?o ?z1 ?tr ?z2)
    :precondition (and (diffpush ?o ?z1 ?tr ?z2) (atlatent ?o ?z1) (not (unsafepush ?tr)))
    :effect (and (atlatent ?o ?z2) (not (atlatent ?o ?z1))))

  (:derived (unsafepose ?b ?p)
    (exists (?b2 ?p2) (and (atpose ?b2 ?p2) (not (= ?b ?b2)) (not (cfreepose ?b ?p ?b2 ?p2)))))

  ; the arm carrying b along t against every other placed box (b moves with the arm)
  (:derived (unsafetraj ?t ?b)
    (exists (?b2 ?p2) (and (atpose ?b2 ?p2) (not (= ?b ?b2)) (not (cfreetraj ?t ?b2 ?p2)))))

  ; Unsafe(o, z_t) of the paper, for every state of the push, against every placed box
  (:derived (unsafepush ?tr)
    (exists (?b2 ?p2) (and (atpose ?b2 ?p2) (not (cfreepush ?tr ?b2 ?p2)))))

  (:derived (stowed ?b)
    (exists (?p) (and (stowpose ?b ?p) (atpose ?b ?p)))))
