% PLACEBO rule pack for the highway: deliberately wrong world knowledge.
%
% Same label (crash, -1) and same inputs as rules/highway_crash.pl (adapter
% dio_bench.envs.highway:highway_facts), the same structure and the same time-to-collision
% table, so the `placebo` arm shapes with the same scale and about the same magnitude, from rules
% that misread the world. It reads the adapter's sign conventions backwards and ignores what the
% other drivers do:
%
%   1. mirrored lanes: it takes lane offset -1 for the lane on the ego's right (and
%      lane_exists(left) for a lane at +1), so it sends LANE_LEFT into the lane the adapter
%      reports as +1, and vice versa;
%   2. closing speeds as opening speeds: it takes closing bin c3 for a vehicle pulling away at
%      8+ m/s and c0 for one closing in (for vehicles ahead and behind alike), so it fears the
%      vehicle that keeps its distance and ignores the one the ego is running into;
%   3. other drivers never brake, change lane or swerve.
%
% It still fears very short gaps (the g1 row of the table is high whatever the closing bin), so
% it is not pure noise; but where it is confident it is mostly wrong and it misses most crashes.
% Measured on held-out rollouts (docs/highway.md, "Placebo pack"): Brier score no better than
% always predicting the base rate, about four times the real pack's.

% ------------------------------------------------ input vocabulary (as the real pack)
offset(-1). offset(0). offset(1).
side(-1). side(1).
gap_bin(g1). gap_bin(g2). gap_bin(g3).
closing_bin(c0). closing_bin(c1). closing_bin(c2). closing_bin(c3).

dio_input(ahead(O,G,C)) :- offset(O), gap_bin(G), closing_bin(C).
dio_input(beside(O)) :- side(O).
dio_input(behind(O,C)) :- offset(O), closing_bin(C).
dio_key(action/1).
dio_key(lane_exists/1).
dio_key(ego_speed/1).

dio_label(crash, -1).

% ---------------------------------------------------------------- the ego's action
% Belief 1: the target lane offset of a lane change, mirrored.
target(1) :- action(lane_left), lane_exists(left).
target(-1) :- action(lane_right), lane_exists(right).
target(0) :- action(lane_left), \+ lane_exists(left).
target(0) :- action(lane_right), \+ lane_exists(right).
target(0) :- action(idle).
target(0) :- action(faster).
target(0) :- action(slower).

% FASTER adds one bin of closing speed on the vehicles ahead, SLOWER removes one.
speed_shift(1) :- action(faster), \+ ego_speed(high).
speed_shift(-1) :- action(slower), \+ ego_speed(low).
speed_shift(0) :- action(faster), ego_speed(high).
speed_shift(0) :- action(slower), ego_speed(low).
speed_shift(0) :- action(A), A \= faster, A \= slower.
braking(yes) :- action(slower).
braking(no) :- action(A), A \= slower.

plan(T, S, B) :- target(T), speed_shift(S), braking(B).
crash :- ahead(O,G,C), plan(T,S,_), vehicle_hit(T,S,O,G,C).
crash :- plan(T,S,B), crash_under(T,S,B).

in_path(T, T, full) :- offset(T).
in_path(T, 0, leaving) :- side(T).

% Belief 2: the closing bin read as an opening speed, so its closing index runs backwards.
closing_index(c0, 3). closing_index(c1, 2). closing_index(c2, 1). closing_index(c3, 0).

% ---------------------------------------------------------------- other drivers
% Belief 3: every vehicle ahead keeps its lane and its speed.
vehicle_hit(T,S,O,G,C) :-
    in_path(T,O,How), reaches(O,G,C,How), closing_index(C,K),
    E0 is K + S, E1 is max(E0, 0), E is min(E1, 4), hits_front(O,G,C,E).
reaches(_,_,_,full).
0.5::reaches(O,G,C,leaving) :- ahead(O,G,C).

% ------------------------------------------------ crash rules (the real pack's tables)
hit_p(g1, 0, 0.12). hit_p(g1, 1, 0.70). hit_p(g1, 2, 0.97). hit_p(g1, 3, 0.99). hit_p(g1, 4, 0.99).
hit_p(g2, 0, 0.00). hit_p(g2, 1, 0.04). hit_p(g2, 2, 0.35). hit_p(g2, 3, 0.88). hit_p(g2, 4, 0.97).
hit_p(g3, 0, 0.00). hit_p(g3, 1, 0.00). hit_p(g3, 2, 0.01). hit_p(g3, 3, 0.11). hit_p(g3, 4, 0.30).
P::hits_front(O,G,C,E) :- ahead(O,G,C), hit_p(G,E,P), P > 0.

% Changing lane into a vehicle alongside, on the mirrored side (belief 1).
0.75::hits_side(T) :- beside(T).
crash_under(T,_,_) :- side(T), hits_side(T).

% Changing lane in front of a vehicle behind in the target lane, its closing bin read backwards
% (belief 2).
rear_p(c0, 0.50). rear_p(c1, 0.30). rear_p(c2, 0.10). rear_p(c3, 0.01).
P::hit_from_behind(T,C) :- side(T), behind(T,C), rear_p(C,P).
crash_under(T,_,_) :- hit_from_behind(T,_).
% Braking in front of a close follower in the ego's own lane that it believes closes in.
0.05::rear_ended(C) :- behind(0,C), C \= c3.
crash_under(0,_,yes) :- rear_ended(_).
