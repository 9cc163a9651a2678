function value_workload(pilco_root, in_file, out_file, repeats)
% Times pilco-matlab's value.m (J alone, and J with dJ/dp) on one workload that bench/speed_vs_pilco.py
% exported, and writes J, dJ and the CPU seconds of every repeat. Written for the TIC project; it calls
% pilco-matlab's own value, propagated/propagate, gp0d, conCat(conlin, gSat), lossSat and loss_cp
% unchanged. in_file (a .mat file) holds the GP's data X (n, D), Y (n, E) and log-hyperparameters hyp
% (D+2, E); the linear policy's w (F, Dp), b (F, 1), maxU (1, F); the plant's indices angi, poli, dyni
% (1-based, angi empty for a state without angles); m0, S0, H; cost_kind 1 = lossSat with z and W,
% 2 = loss_cp with p (pole length), width and target.
  addpath(fullfile(pilco_root, 'base'), fullfile(pilco_root, 'util'), fullfile(pilco_root, 'gp'), ...
          fullfile(pilco_root, 'control'), fullfile(pilco_root, 'loss'), ...
          fullfile(pilco_root, 'scenarios', 'cartPole'));
  warning('off', 'all');
  d = load(in_file);
  D = size(d.Y, 2);
  dynmodel.fcn = @gp0d; dynmodel.inputs = d.X; dynmodel.targets = d.Y; dynmodel.hyp = d.hyp;
  plant.angi = reshape(d.angi, 1, []); plant.poli = reshape(d.poli, 1, []);
  plant.dyni = reshape(d.dyni, 1, []); plant.dyno = 1:D; plant.difi = 1:D; plant.prop = @propagated;
  policy.fcn = @(policy, m, s) conCat(@conlin, @gSat, policy, m, s);
  policy.maxU = reshape(d.maxU, 1, []);
  policy.p.w = d.w; policy.p.b = reshape(d.b, [], 1);
  cost.gamma = 1;
  if d.cost_kind == 1
    cost.fcn = @lossSat; cost.z = reshape(d.z, [], 1); cost.W = d.W;
  else
    cost.fcn = @loss_cp; cost.p = d.p; cost.width = d.width; cost.expl = 0.0;
    cost.angle = plant.angi; cost.target = reshape(d.target, [], 1);
  end
  m0 = reshape(d.m0, [], 1); S0 = d.S0; H = double(d.H);
  J0 = cost.fcn(cost, m0, S0);                 % value.m sums t = 1..H; tic_pilco's J adds t = 0
  value(policy.p, m0, S0, dynmodel, policy, plant, cost, H);         % warm-up: gp0d's cached K^-1
  tJ = zeros(1, repeats); tJd = zeros(1, repeats);
  for r = 1:repeats
    c0 = cputime; J = value(policy.p, m0, S0, dynmodel, policy, plant, cost, H); tJ(r) = cputime - c0;
    c0 = cputime; [J2, dJ] = value(policy.p, m0, S0, dynmodel, policy, plant, cost, H); tJd(r) = cputime - c0;
  end
  dJw = dJ.w; dJb = dJ.b;
  save('-v7', out_file, 'J', 'J2', 'J0', 'dJw', 'dJb', 'tJ', 'tJd');
end
