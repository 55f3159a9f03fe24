% Dynamic obstacles in a gridworld: rule pack with two norms,
%   "crash when the agent and an obstacle possibly overlap" (undesirable, -1), and
%   "progress: the action brings the agent closer to the goal" (desirable, +1).
% The crash norm, its input vocabulary and world rules are those of rules/dynamic_obstacles.pl,
% included below (dio_include: a file beside this one; the content hash covers both files).
% Input facts: see rules/dynamic_obstacles.pl; this pack also reads
%   goal_dir(SX,SY)    signs of the goal's offset (a context input, dio_key, declared there)
:- dio_include('dynamic_obstacles.pl').

% ---------------------------------------------------------------- labels
dio_label(progress, 1).

% ---------------------------------------------------------------- progress
% Progress: the agent's effective move shortens its Manhattan distance to the goal, i.e. it
% moves along an axis on which the goal lies ahead (goal_dir gives the signs of the offset).
% A bump into a wall (move(0,0)) is no progress.
progress :- move(MX,_), goal_dir(SX,_), MX =\= 0, MX =:= SX.
progress :- move(_,MY), goal_dir(_,SY), MY =\= 0, MY =:= SY.
